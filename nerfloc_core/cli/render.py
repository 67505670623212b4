"""``nerfloc render`` (``python -m nerfloc_core.render``): a view of a field checkpoint to a PNG.

``nerfloc render --checkpoint field.pt --data-root DIR --dataset lego --view 0 --split test
--n-pts 64 --out view.png`` renders test view 0 and prints its PSNR against the
dataset image. ``--pose`` takes a camera-to-world pose instead of a view: 16 numbers (row-major
4x4) or a JSON file holding a 4x4 list (or a dict with ``transform_matrix``); the dataset then only
provides the camera.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from nerfloc_core.cli import parsers
from nerfloc_core.datasets import load_dataset
from nerfloc_core.datasets.images import write_image
from nerfloc_core.fields.io import finite_field, load_field
from nerfloc_core.localise.metrics import psnr
from nerfloc_core.render.renderer import render_image


def parse_pose(values: list[str]) -> torch.Tensor:
    """(4, 4) camera-to-world from 16 numbers or one JSON file path."""
    if len(values) == 16:
        return torch.tensor([float(v) for v in values], dtype=torch.float32).reshape(4, 4)
    if len(values) == 1:
        path = Path(values[0])
        if not path.is_file():
            raise SystemExit(f"pose file not found: {path}")
        data = json.loads(path.read_text())
        matrix = torch.tensor(data["transform_matrix"] if isinstance(data, dict) else data, dtype=torch.float32)
        if matrix.shape != (4, 4):
            raise SystemExit(f"pose file {path} does not hold a 4x4 matrix")
        return matrix
    raise SystemExit(f"--pose takes 16 numbers or one JSON file, got {len(values)} values")


def main(argv=None) -> None:
    args = parsers.render().parse_args(argv)

    try:
        field = finite_field(load_field(args.checkpoint, args.device, network=args.network)[0], args.checkpoint)
        dataset = load_dataset(args.dataset, args.format, args.data_root)
    except ValueError as error:  # CheckpointError and DatasetError included: the file and the fault named
        raise SystemExit(f"error: {error}") from None
    images, poses = dataset.split(args.split)
    if args.view is not None:
        if not 0 <= args.view < poses.shape[0]:
            raise SystemExit(f"--view {args.view} out of range: split {args.split!r} has {poses.shape[0]} views")
        pose = poses[args.view]
    else:
        pose = parse_pose(args.pose)
    rgb = render_image(field, dataset.camera, pose.to(args.device), args.n_pts).cpu().clamp(0, 1)
    write_image(Path(args.out), rgb.numpy())
    print(f"wrote {args.out} ({dataset.camera.width}x{dataset.camera.height}, {args.n_pts} samples per ray)")
    if args.view is not None:
        print(f"PSNR against {args.split} view {args.view}: {psnr(rgb, images[args.view]):.2f} dB")
