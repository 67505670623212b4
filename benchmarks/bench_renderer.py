"""Renderer throughput with NeRFMLP against the matmul peak, per precision, measured in the same run.

For fp32 and bf16: the peak (a square matmul in that precision), the renderer's points per second
rendering pixel batches with the nerf-pytorch MLP in that precision, and their ratio to
``peak / 1.187 MFLOP per point``; then the bf16/fp32 speed-up and the PSNR of bf16 renders against
fp32 ones. Rounds alternate the measurements so that load from other processes affects all alike;
medians are reported.

    python benchmarks/bench_renderer.py [--rounds 5] [--seconds 2] [--device cpu] [--threads N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from nerfloc_core.datasets.procedural import camera_poses, procedural_camera
from nerfloc_core.fields.nerf_mlp import NeRFMLP, cpu_has_amx
from nerfloc_core.render.renderer import render_pixels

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


def matmul_flops(device: str, dtype: torch.dtype, size: int = 2048):
    a, b = (torch.randn(size, size, device=device, dtype=dtype) for _ in range(2))
    return lambda: (a @ b, 2 * size ** 3)[1]


def render_setup(device: str, n_poses: int, n_pixels: int, n_pts: int, chunk_points: int | None):
    field = NeRFMLP().to(device).eval()
    camera = procedural_camera(200)
    poses = camera_poses(0, n_poses)["test"].to(device)
    pixels = torch.randint(0, 200, (n_pixels, 2), device=device)
    return field, lambda: render_pixels(field, camera, poses, pixels, n_pts, chunk_points)


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(-10.0 * torch.log10(torch.mean((a - b) ** 2)))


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
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"])
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)
    dtypes = {"fp32": torch.float32, "bf16": torch.bfloat16}
    field, render = render_setup(args.device, args.poses, args.pixels, args.pts, args.chunk_points)
    peaks = {p: [] for p in args.precisions}
    rates = {p: [] for p in args.precisions}
    with torch.inference_mode():
        matmuls = {p: matmul_flops(args.device, dtypes[p]) for p in args.precisions}
        images = {}
        for precision in args.precisions:
            field.precision = precision
            images[precision] = render().rgb
        for _ in range(args.rounds):
            for precision in args.precisions:
                field.precision = precision
                peaks[precision].append(timed_rate(matmuls[precision], args.seconds, sync))
                rates[precision].append(timed_rate(lambda: render().points_queried, args.seconds, sync))
    print(f"device {args.device}, threads {torch.get_num_threads()}, {args.poses} poses x {args.pixels} pixels "
          f"x {args.pts} pts, chunk {args.chunk_points or 'field default'}, AMX: {cpu_has_amx()}")
    for precision in args.precisions:
        peak, rate = statistics.median(peaks[precision]), statistics.median(rates[precision])
        bound = peak / MLP_FLOP_PER_POINT
        print(f"{precision}: matmul peak {peak / 1e9:.1f} GFLOP/s; renderer + NeRFMLP {rate:,.0f} points/s; "
              f"ratio to peak / 1.187 MFLOP: {rate / bound:.3f} "
              f"(per round: {', '.join(f'{r / (p / MLP_FLOP_PER_POINT):.3f}' for p, r in zip(peaks[precision], rates[precision]))})")
    if {"fp32", "bf16"} <= set(args.precisions):
        speedups = [b / f for b, f in zip(rates["bf16"], rates["fp32"])]
        print(f"bf16 / fp32 renderer speed per round: {', '.join(f'{s:.2f}' for s in speedups)}; "
              f"median {statistics.median(speedups):.2f}x; PSNR of bf16 against fp32 renders: "
              f"{psnr(images['bf16'], images['fp32']):.1f} dB")


if __name__ == "__main__":
    main()
