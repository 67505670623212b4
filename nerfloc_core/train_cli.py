"""CLI of :mod:`nerfloc_core.train`: ``python -m nerfloc_core.train --data-root DIR --dataset lego --out DIR``.

Every :class:`~nerfloc_core.train.TrainConfig` knob is a flag (``--batch-rays``, ``--resolutions 64 96 ...``).
"""

from __future__ import annotations

import argparse

import torch

from nerfloc_core import train
from nerfloc_core.train import TrainConfig, train_field


def parse_args(argv=None) -> tuple[argparse.Namespace, TrainConfig]:
    parser = argparse.ArgumentParser(description=train.__doc__.split("\n\n")[0])
    parser.add_argument("--data-root", default=None, help="data root (else $NERFLOC_DATA_ROOT, else ./data)")
    parser.add_argument("--dataset", required=True, help="scene name, e.g. lego, fern, procedural")
    parser.add_argument("--format", default=None, help="blender, llff, nerfstudio or procedural (default: from the name)")
    parser.add_argument("--out", required=True, help="output directory (rerun with it to resume)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (default: torch's choice)")
    for name, knob in TrainConfig.model_fields.items():
        default = knob.default
        flag = f"--{name.replace('_', '-')}"
        if isinstance(default, tuple):
            parser.add_argument(flag, type=type(default[0]), nargs="+", default=default)
        elif isinstance(default, bool):  # --carve-background / --no-carve-background (type=bool reads "False" as True)
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=default)
        else:
            parser.add_argument(flag, type=type(default), default=default)
    args = parser.parse_args(argv)
    config = TrainConfig(**{name: getattr(args, name) for name in TrainConfig.model_fields})
    return args, config


def main(argv=None) -> None:
    from nerfloc_core.datasets import load_dataset

    args, config = parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    dataset = load_dataset(args.dataset, args.format, args.data_root)
    summary = train_field(dataset, config, args.out, progress_bar=not args.quiet)
    meta = summary.metadata
    print(f"{meta['dataset']}: {meta['steps']} steps in {meta['train_seconds']:.0f} s; test PSNR over "
          f"{meta['test_views']} views: " + ", ".join(f"{k} {v:.2f} dB" for k, v in meta["test_psnr"].items()))
    print(f"wrote {summary.field_path} and {summary.field_path.with_suffix('.json')}")


if __name__ == "__main__":
    main()
