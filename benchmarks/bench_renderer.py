"""Renderer throughput with NeRFMLP against the fp32 matmul peak, measured in the same run.

Prints the peak (square fp32 matmul), the renderer's points per second rendering pixel batches
with the nerf-pytorch MLP, and their ratio to ``peak / 1.187 MFLOP per point``. Rounds alternate
the two measurements so that load from other processes affects both alike; medians are reported.

    python benchmarks/bench_renderer.py [--rounds 5] [--seconds 2] [--device cpu] [--threads N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from nerfloc_core.datasets.procedural import camera_poses, procedural_camera
from nerfloc_core.fields.nerf_mlp import NeRFMLP
from nerfloc_core.renderer import render_pixels

MLP_FLOP_PER_POINT = 1.187e6


def timed_rate(work, seconds: float, sync) -> float:
    """Units of work per second: repeat ``work()`` (returns units done) for about ``seconds``."""
    work()
    sync()
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        done += work()
    sync()
    return done / (time.perf_counter() - start)


def matmul_flops(device: str, size: int = 2048):
    a, b = (torch.randn(size, size, device=device) for _ in range(2))
    return lambda: (a @ b, 2 * size ** 3)[1]


def render_points(device: str, n_poses: int, n_pixels: int, n_pts: int, chunk_points: int | None):
    field = NeRFMLP().to(device).eval()
    camera = procedural_camera(200)
    poses = camera_poses(0, n_poses)["test"].to(device)
    pixels = torch.randint(0, 200, (n_pixels, 2), device=device)
    return lambda: render_pixels(field, camera, poses, pixels, n_pts, chunk_points).points_queried


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--poses", type=int, default=8)
    parser.add_argument("--pixels", type=int, default=128)
    parser.add_argument("--pts", type=int, default=64)
    parser.add_argument("--chunk-points", type=int, default=None)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's, one per core)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)
    matmul = matmul_flops(args.device)
    render = render_points(args.device, args.poses, args.pixels, args.pts, args.chunk_points)
    peaks, rates = [], []
    with torch.inference_mode():
        for _ in range(args.rounds):
            peaks.append(timed_rate(matmul, args.seconds, sync))
            rates.append(timed_rate(render, args.seconds, sync))
    peak, rate = statistics.median(peaks), statistics.median(rates)
    bound = peak / MLP_FLOP_PER_POINT
    print(f"device {args.device}, threads {torch.get_num_threads()}, {args.poses} poses x {args.pixels} pixels "
          f"x {args.pts} pts, chunk {args.chunk_points or 'field default'}")
    print(f"fp32 matmul peak: {peak / 1e9:.1f} GFLOP/s (rounds: {', '.join(f'{p / 1e9:.1f}' for p in peaks)})")
    print(f"renderer + NeRFMLP: {rate:,.0f} points/s (rounds: {', '.join(f'{r:,.0f}' for r in rates)})")
    print(f"peak / 1.187 MFLOP = {bound:,.0f} points/s; ratio {rate / bound:.3f} (target >= 0.85)")
    print(f"ratio per round: {', '.join(f'{r / (p / MLP_FLOP_PER_POINT):.3f}' for p, r in zip(peaks, rates))}")


if __name__ == "__main__":
    main()
