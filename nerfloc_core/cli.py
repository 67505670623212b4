"""The ``nerfloc`` command: one entry point for the core's command lines.

    nerfloc track --dataset procedural --field exact --sampler MSERrand --frames 10
    nerfloc localise --dataset procedural --field exact --sampler MSERrand
    nerfloc train --data-root ../shared/datasets --dataset lego --out fields/lego --minutes 10
    nerfloc render --checkpoint fields/lego/field.pt --dataset lego --view 0 --out view.png

Each subcommand is the ``main(argv)`` of a module that also runs as ``python -m``; ``nerfloc
COMMAND --help`` gives its flags. Installed as a console script (``[project.scripts]``); without
the install, ``python -m nerfloc_core.cli`` is the same command.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module whose main(argv) runs it, what it does)
COMMANDS = {
    "track": ("nerfloc_core.track_cli", "track a moving camera: a sequence of frames, each from the last estimate"),
    "localise": ("nerfloc_core.localise_cli", "run one localisation trial (Algorithm 1), or localise a photo"),
    "train": ("nerfloc_core.train_cli", "train a radiance field on a dataset"),
    "render": ("nerfloc_core.render_cli", "render a test view of a trained field and print its PSNR"),
}


def parser() -> argparse.ArgumentParser:
    described = "\n".join(f"  {name:10s}{about}" for name, (_, about) in COMMANDS.items())
    command = argparse.ArgumentParser(
        prog="nerfloc", description="Sampling-based camera localisation with pre-trained radiance fields.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"commands:\n{described}\n\n`nerfloc COMMAND --help` lists a command's flags.")
    command.add_argument("command", choices=COMMANDS, metavar="COMMAND", help=f"one of {', '.join(COMMANDS)}")
    command.add_argument("args", nargs=argparse.REMAINDER, help="the command's flags")
    return command


def main(argv: list[str] | None = None) -> int:
    """Run ``nerfloc COMMAND ARGS...``; 0 when the command returns (its own errors exit non-zero)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in COMMANDS:  # its flags, --help included, are the command's own
        name, rest = argv[0], argv[1:]
    else:
        parsed = parser().parse_args(argv)  # --help, or an unknown command named
        name, rest = parsed.command, parsed.args
    importlib.import_module(COMMANDS[name][0]).main(rest)
    return 0


if __name__ == "__main__":
    sys.exit(main())
