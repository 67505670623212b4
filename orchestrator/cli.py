"""The ``nerfloc`` command: every entry point as a subcommand, and the orchestrator commands' flags.

    nerfloc launch experiments/quickstart.yaml
    nerfloc aggregate results/quickstart --out report/
    nerfloc localise --dataset procedural --field procedural --sampler MSERrand
    nerfloc COMMAND --help

Each subcommand is the ``main(argv)`` of a module that also runs as ``python -m`` (``COMMANDS``).
The flags of the orchestrator's commands are made here, those of the science commands in
:mod:`nerfloc_core.cli.parsers`; neither imports what a command runs, so ``--help`` and a bad
flag are answered before torch, Ray, MLflow or pandas load. A command's module is imported by
name only once its flags are read. Installed as a console script (``[project.scripts]``);
without the install, ``python -m orchestrator.cli`` is the same command.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from dataclasses import dataclass
from pathlib import Path

from nerfloc_core.cli.flags import HelpFormatter, command_parser
from nerfloc_core.logs import add_flags


@dataclass(frozen=True)
class Command:
    about: str  # one line for `nerfloc --help`
    flags: str  # "module:function" building its argparse parser
    runs: str  # module whose main(argv) runs it


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def launch_parser() -> argparse.ArgumentParser:
    parser = command_parser("launch", COMMANDS["launch"].about)
    parser.add_argument("grid", help="grid YAML file (experiments/*.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a grid setting, e.g. --set field.train.minutes=0.5 (repeatable)")
    parser.add_argument("--dry-run", action="store_true",
                        help="report trials, forward passes, missing data, time; start nothing")
    parser.add_argument("--address", help="join the Ray cluster at this address (default: a local Ray on 127.0.0.1)")
    parser.add_argument("--retry-failed", action="store_true", help="rerun trials recorded as failed")
    parser.add_argument("--skip-missing", action="store_true", help="leave out datasets that are not found")
    parser.add_argument("--data-root",
                        help="folder of the datasets (default: $NERFLOC_DATA_ROOT, the grid's data_root, ./data)")
    parser.add_argument("--results", help="results location, a path or URI (default: the grid's results.dir)")
    parser.add_argument("--models", help="trained-field cache location (default: the grid's results.models)")
    parser.add_argument("--allow-no-auth", action="store_true",
                        help="join an --address cluster even with RAY_AUTH_MODE=disabled (anyone who reaches it "
                             "can run code)")
    parser.add_argument("--workers", type=positive_int, help="worker slots (default: as many as the cluster fits)")
    parser.add_argument("--no-mlflow", action="store_true", help="do not log to MLflow (Parquet only)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-aggregate", action="store_true", help="do not run nerfloc aggregate at the end")
    add_flags(parser)
    return parser


def aggregate_parser() -> argparse.ArgumentParser:
    parser = command_parser("aggregate", COMMANDS["aggregate"].about + ": tables/<name>.{md,tex,csv}, "
                            "figures/<name>.{png,svg}, report.md and index.html (the dashboard) under --out. It reads "
                            "whatever trials have finished, so it can run while a grid is still running.")
    parser.add_argument("results", help="results location (a directory or a URI)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--te-re-pixels", type=int, default=100, help="N_pixels of the TE/RE table")
    parser.add_argument("--te-re-poses", type=int, default=45, help="N_poses of the TE/RE table")
    add_flags(parser)
    return parser


def sensitivity_parser() -> argparse.ArgumentParser:
    parser = command_parser("sensitivity", COMMANDS["sensitivity"].about)
    parser.add_argument("plan", help="sensitivity YAML file (experiments/sensitivity.yaml)")
    parser.add_argument("--only", nargs="+", metavar="VARIANT",
                        help="run only these variants (the report covers every one with results)")
    parser.add_argument("--report-only", action="store_true", help="launch nothing; rebuild the report")
    parser.add_argument("--results", help="folder of the variants' results (default: the plan's results)")
    parser.add_argument("--data-root", help="passed to nerfloc launch")
    parser.add_argument("--workers", help="passed to nerfloc launch")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="passed to nerfloc launch for every variant (e.g. n_poses=[45] to run one "
                             "setting of the grid first: trial ids do not depend on the grid's other settings)")
    add_flags(parser)
    return parser


def snapshot_parser() -> argparse.ArgumentParser:
    parser = command_parser("snapshot", COMMANDS["snapshot"].about)
    parser.add_argument("sources", nargs="+", help="results locations (local paths or URIs)")
    parser.add_argument("target", help="local folder for the snapshot")
    parser.add_argument("--grid", help="keep only this grid's trials and store it as grid.yaml (default: every "
                        "row, the first source's grid.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override of --grid's settings")
    parser.add_argument("--complete-cells", action="store_true", help="with --grid: keep only the cells (a dataset, "
                        "N_poses, N_pixels, N_pts, seed) in which every sampler and mode of the grid has finished ok")
    add_flags(parser)
    return parser


def sync_mlflow_parser() -> argparse.ArgumentParser:
    parser = command_parser("sync-mlflow", COMMANDS["sync-mlflow"].about)
    parser.add_argument("results", help="results location (path or URI) of a launched grid")
    parser.add_argument("--tracking-uri",
                        help="MLflow tracking URI (default: $MLFLOW_TRACKING_URI, the grid's, else sqlite in the "
                             "results)")
    parser.add_argument("--experiment", help="MLflow experiment (default: the grid's mlflow.experiment, else its name)")
    parser.add_argument("--timeout", type=float, default=3600.0,
                        help="give up after this many seconds in all (a server that trickles never times out a "
                             "request)")
    add_flags(parser)
    return parser


SCIENCE = "nerfloc_core.cli"
COMMANDS = {
    "launch": Command("run a grid: validate, lock the results, train missing fields, run the trials on Ray, "
                      "aggregate", "orchestrator.cli:launch_parser", "orchestrator.launch"),
    "aggregate": Command("the paper's tables and figures from a results location, beside the paper's",
                         "orchestrator.cli:aggregate_parser", "orchestrator.aggregate"),
    "sensitivity": Command("a launch per variant of a base grid (the paper's ambiguous choices), one table",
                           "orchestrator.cli:sensitivity_parser", "orchestrator.sensitivity"),
    "snapshot": Command("a compact, committable copy of results locations: one Parquet file per table",
                        "orchestrator.cli:snapshot_parser", "orchestrator.snapshot"),
    "sync-mlflow": Command("make MLflow match a results location (log what it is missing)",
                           "orchestrator.cli:sync_mlflow_parser", "orchestrator.sync_mlflow"),
    "train": Command("train a grid field on a dataset", f"{SCIENCE}.parsers:train", f"{SCIENCE}.train"),
    "render": Command("render a view of a trained field to a PNG and print its PSNR",
                      f"{SCIENCE}.parsers:render", f"{SCIENCE}.render"),
    "localise": Command("run one localisation trial (Algorithm 1), or localise a photo",
                        f"{SCIENCE}.parsers:localise", f"{SCIENCE}.localise"),
    "likelihood-study": Command("the paper's likelihood-against-rotation figure",
                                f"{SCIENCE}.parsers:likelihood_study", f"{SCIENCE}.likelihood_study"),
    "track": Command("track a moving camera: a sequence of frames, each from the last estimate",
                     f"{SCIENCE}.parsers:track", f"{SCIENCE}.track"),
}


def command_flags(name: str) -> argparse.ArgumentParser:
    """The parser of command ``name``, built without importing what it runs."""
    module, function = COMMANDS[name].flags.split(":")
    return getattr(importlib.import_module(module), function)()


def parser() -> argparse.ArgumentParser:
    described = "\n".join(f"  {name:17s}{command.about}" for name, command in COMMANDS.items())
    top = argparse.ArgumentParser(
        prog="nerfloc", description="Sampling-based camera localisation with pre-trained radiance fields.",
        formatter_class=HelpFormatter,
        epilog=f"commands:\n{described}\n\n`nerfloc COMMAND --help` lists a command's flags.")
    top.add_argument("command", choices=COMMANDS, metavar="COMMAND", help=f"one of {', '.join(COMMANDS)}")
    top.add_argument("args", nargs=argparse.REMAINDER, help="the command's flags")
    return top


def main(argv: list[str] | None = None) -> int:
    """Run ``nerfloc COMMAND ARGS...``: its exit status (0 for a command that returns no number)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in COMMANDS:
        parser().parse_args(argv)  # --help, or the command missing or unknown: exits
    name, rest = argv[0], argv[1:]
    command_flags(name).parse_args(rest)  # --help and flag errors answered here, before the command's imports
    status = importlib.import_module(COMMANDS[name].runs).main(rest)
    return status if isinstance(status, int) else 0


if __name__ == "__main__":
    sys.exit(main())
