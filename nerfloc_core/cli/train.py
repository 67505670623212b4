"""``nerfloc train`` (``python -m nerfloc_core.train``): train a grid field on a dataset.

    nerfloc train --data-root DIR --dataset lego --out fields/lego --minutes 10

Every :class:`~nerfloc_core.train.TrainConfig` setting is a flag (``--batch-rays``, ``--resolutions 64 96 ...``;
:func:`.parsers.train`).
"""

from __future__ import annotations

import argparse

import torch

from nerfloc_core.cli import parsers
from nerfloc_core.cli.flags import settings
from nerfloc_core.datasets import load_dataset
from nerfloc_core.train import TrainConfig, train_field


def parse_args(argv=None) -> tuple[argparse.Namespace, TrainConfig]:
    """(the flags, the TrainConfig they set)."""
    args = parsers.train().parse_args(argv)
    return args, TrainConfig(**settings(args, "TrainConfig"))


def main(argv=None) -> None:
    args, config = parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    dataset = load_dataset(args.dataset, args.format, args.data_root)
    summary = train_field(dataset, config, args.out, progress_bar=not args.quiet)
    meta = summary.metadata
    print(f"{meta['dataset']}: {meta['steps']} steps in {meta['train_seconds']:.0f} s; test PSNR over "
          f"{meta['test_views']} views: " + ", ".join(f"{k} {v:.2f} dB" for k, v in meta["test_psnr"].items()))
    print(f"wrote {summary.field_path} and {summary.field_path.with_suffix('.json')}")
