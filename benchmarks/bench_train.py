"""Train a GridField on a dataset for a time budget and print its figures (same arguments as
``python -m nerfloc_core.train``).

Prints the PSNR-vs-time curve, the final test PSNR (marched, and rendered by the renderer at each
N_pts), and how fast the trained field answers the renderer (points per second of a full test view
at N_pts 64, and of ``forward`` alone on the same points), with the machine's load before and after.

    python benchmarks/bench_train.py --data-root DIR --dataset lego --minutes 10 --clock cpu --out /tmp/lego10
"""

from __future__ import annotations

import os
import time

import torch

from nerfloc_core.render.backend import render_backend
from nerfloc_core.render.compositing import sample_depths
from nerfloc_core.datasets import load_dataset
from nerfloc_core.fields import load_field
from nerfloc_core.render.rays import camera_rays
from nerfloc_core.render.renderer import render_image
from nerfloc_core.train import train_field
from nerfloc_core.cli.train import parse_args


def load_average() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def timed(function) -> tuple[float, float]:
    """(wall seconds, this process's CPU seconds) of ``function()``: on a shared machine the CPU
    seconds say what an unshared core would take."""
    wall, cpu = time.perf_counter(), time.process_time()
    function()
    return time.perf_counter() - wall, time.process_time() - cpu


@torch.no_grad()
def field_speed(field, dataset, n_pts: int = 64) -> dict:
    """Points per wall and per CPU second of render_image on test view 0, and of field.forward alone
    on the same points."""
    camera, pose = dataset.camera, dataset.split("test")[1][0]
    rays = camera_rays(camera, pose[None])  # in render space, as the renderer samples them
    origins, directions, view_dirs = rays.origins, rays.directions, rays.view_dirs
    n_rays = origins.shape[0]
    depths = sample_depths(origins.new_full((n_rays,), camera.near), origins.new_full((n_rays,), camera.far), n_pts)
    points = (origins[:, None] + directions[:, None] * depths[..., None]).reshape(-1, 3)
    dirs = view_dirs[:, None].expand(-1, n_pts, 3).reshape(-1, 3)
    chunk = render_backend(field, "cpu").chunk_points(field)

    def forward_only():
        for i in range(0, points.shape[0], chunk):
            field(points[i:i + chunk], dirs[i:i + chunk])

    rates = {}
    for name, function in (("render_image", lambda: render_image(field, camera, pose, n_pts)),
                           ("forward", forward_only)):
        wall, cpu = timed(function)
        rates[name] = (points.shape[0] / wall, points.shape[0] / cpu)
    return rates


def main() -> None:
    args, config = parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    print(f"load average before: {load_average()}; torch threads {torch.get_num_threads()}")
    dataset = load_dataset(args.dataset, args.format, args.data_root)
    summary = train_field(dataset, config, args.out, progress_bar=not args.quiet)
    meta = summary.metadata
    print(f"load average after: {load_average()}")
    print(f"{meta['dataset']}: {meta['steps']} steps, {meta['train_seconds']:.0f} s {meta['train_clock']} "
          f"({meta['train_wall_seconds']:.0f} s wall) of training; final eval {meta['eval_seconds']:.0f} s")
    for point in meta["curve"]:
        print(f"  curve: {point['seconds']:7.1f} s  step {point['step']:5d}  PSNR {point['psnr']:.2f} dB (subset)")
    for key, value in meta["test_psnr"].items():
        print(f"  test PSNR {key}: {value:.2f} dB over {meta['test_views']} views")
    field = load_field(summary.field_path)[0]
    for n_pts in config.eval_pts:
        for name, (per_wall, per_cpu) in field_speed(field, dataset, n_pts).items():
            print(f"field speed, {name} at N_pts {n_pts}: {per_wall / 1e6:.2f} M points per wall s, "
                  f"{per_cpu / 1e6:.2f} M points per CPU s")


if __name__ == "__main__":
    main()
