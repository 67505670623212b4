"""GPU check: the NeRF MLP field rendered in fp32, TF32 and bf16, compared against fp32.

Renders one fixed batch of rays (Blender-like views of radius 4, seeded pixels) with ``NeRFMLP``
(seeded random weights, or a nerf-pytorch checkpoint) in each precision and prints, per
precision, the points per second, the largest absolute colour difference and the PSNR against
the fp32 render, and the time the full grid's forward passes (counted from the grid file) would
take on this device at that rate. That time is a lower bound: it assumes trials are batched
enough to keep the GPU as busy as this batch does (``resources.batch_trials``), and leaves out
sampling, resampling and scheduling. For comparison it also times, in fp32, the paper's smallest
trial (5 poses x 100 pixels) alone in a forward pass, which is what a GPU gets without batching.

    python benchmarks/gpu_check.py [--checkpoint lego.tar] [--grid experiments/full_grid.yaml]
    python benchmarks/gpu_check.py --cpu     # a quick smoke run of the same code on the CPU

TF32 is ``torch.backends.cuda.matmul.allow_tf32`` (it changes CUDA matmuls only, so on the CPU
it renders exactly as fp32); bf16 is ``torch.autocast(device, dtype=torch.bfloat16)``.
"""

from __future__ import annotations

import argparse
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch

from nerfloc_core.datasets.procedural import camera_poses, procedural_camera
from nerfloc_core.fields.nerf_mlp import NeRFMLP, load_nerf_pytorch
from nerfloc_core.render.renderer import render_pixels
from orchestrator.grid import expand, load_grid

PRECISIONS = ("fp32", "tf32", "bf16")
RESOLUTION = 800  # the Blender scenes' image size
REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Batch:
    """The fixed work: poses (n_poses, 4, 4), pixels (n_pixels, 2), samples per ray."""

    poses: torch.Tensor
    pixels: torch.Tensor
    n_pts: int


@dataclass(frozen=True)
class PrecisionResult:
    precision: str
    points_per_second: float
    max_abs_diff: float  # against the fp32 render
    psnr_db: float  # against the fp32 render; inf when identical


@contextmanager
def precision(name: str, device: torch.device):
    """Run the block in fp32, TF32 (CUDA matmuls) or bf16 autocast."""
    if name not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {name!r}")
    previous = torch.backends.cuda.matmul.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = name == "tf32"
    try:
        if name == "bf16":
            with torch.autocast(device.type, dtype=torch.bfloat16):
                yield
        else:
            yield
    finally:
        torch.backends.cuda.matmul.allow_tf32 = previous


def fixed_batch(n_poses: int, n_pixels: int, n_pts: int, device: torch.device, seed: int = 0) -> Batch:
    poses = camera_poses(0, n_poses)["test"].to(device)
    generator = torch.Generator().manual_seed(seed)
    pixels = torch.randint(0, RESOLUTION, (n_pixels, 2), generator=generator).to(device)
    return Batch(poses=poses, pixels=pixels, n_pts=n_pts)


def build_field(device: torch.device, checkpoint: str | None = None, seed: int = 0) -> NeRFMLP:
    """A nerf-pytorch checkpoint's coarse network, or NeRFMLP with seeded random weights."""
    if checkpoint:
        return load_nerf_pytorch(checkpoint, device=device)
    torch.manual_seed(seed)
    return NeRFMLP().to(device).eval()


def psnr(image: torch.Tensor, reference: torch.Tensor) -> float:
    """10 log10(1 / MSE) in dB for colours in [0, 1]; inf when the two are identical."""
    mse = (image.float() - reference.float()).pow(2).mean().item()
    return math.inf if mse == 0 else 10.0 * math.log10(1.0 / mse)


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


@torch.inference_mode()
def check_precisions(field: NeRFMLP, batch: Batch, repeats: int, chunk_points: int | None = None,
                     precisions=PRECISIONS) -> list[PrecisionResult]:
    """Render ``batch`` in each precision (fp32 first, the reference): speed and difference to fp32.

    Each precision renders once to warm up (and to give the compared image), then ``repeats``
    more times for the timing.
    """
    device = batch.poses.device
    camera = procedural_camera(RESOLUTION)

    def render():
        return render_pixels(field, camera, batch.poses, batch.pixels, batch.n_pts, chunk_points)

    results, reference = [], None
    for name in ("fp32", *[p for p in precisions if p != "fp32"]):
        with precision(name, device):
            image = render().rgb.float()
            synchronize(device)
            start = time.perf_counter()
            points = sum(render().points_queried for _ in range(repeats))
            synchronize(device)
            seconds = time.perf_counter() - start
        reference = image if reference is None else reference
        results.append(PrecisionResult(precision=name, points_per_second=points / seconds,
                                       max_abs_diff=(image - reference).abs().max().item(),
                                       psnr_db=psnr(image, reference)))
    return results


def grid_workload(path: str | Path) -> tuple[int, int]:
    """(trials, field forward passes) of a grid file, every trial running all its iterations."""
    trials = expand(load_grid(path))
    return len(trials), sum(trial.forward_passes for trial in trials)


def report(results: list[PrecisionResult], n_trials: int, forward_passes: int) -> str:
    lines = ["| precision | points/s | max abs diff vs fp32 | PSNR vs fp32 (dB) | full grid at this rate (h) |",
             "|---|---|---|---|---|"]
    for r in results:
        hours = forward_passes / r.points_per_second / 3600.0
        lines.append(f"| {r.precision} | {r.points_per_second:.3e} | {r.max_abs_diff:.2e} | {r.psnr_db:.1f} "
                     f"| {hours:,.1f} |")
    lines.append(f"full grid: {n_trials:,} trials, {forward_passes:.3e} forward passes (one device, "
                 "fully batched; a lower bound)")
    return "\n".join(lines)


def describe_device(device: torch.device) -> str:
    if device.type == "cuda":
        p = torch.cuda.get_device_properties(device)
        return (f"{p.name}, {p.total_memory / 2**30:.0f} GiB, compute capability {p.major}.{p.minor}, "
                f"torch {torch.__version__}, CUDA {torch.version.cuda}")
    return f"CPU, {torch.get_num_threads()} threads, torch {torch.__version__}"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cpu", action="store_true", help="smoke run on the CPU with a tiny batch")
    parser.add_argument("--checkpoint", help="a nerf-pytorch .tar checkpoint (default: random weights)")
    parser.add_argument("--grid", default=str(REPO / "experiments" / "full_grid.yaml"),
                        help="the grid whose forward passes are projected")
    parser.add_argument("--poses", type=int, help="poses in the batch (default 64; 2 with --cpu)")
    parser.add_argument("--pixels", type=int, help="pixels per pose (default 1024; 32 with --cpu)")
    parser.add_argument("--pts", type=int, default=16, help="samples per ray (the paper's smallest N_pts)")
    parser.add_argument("--repeats", type=int, help="timed renders per precision (default 10; 1 with --cpu)")
    parser.add_argument("--chunk-points", type=int, help="points per field call (default: the renderer's)")
    args = parser.parse_args(argv)

    if args.cpu:
        device = torch.device("cpu")
    elif torch.cuda.is_available():
        device = torch.device("cuda")
    else:
        parser.error("no CUDA device visible to torch; use --cpu for a smoke run on the CPU")
    n_poses = args.poses or (2 if args.cpu else 64)
    n_pixels = args.pixels or (32 if args.cpu else 1024)
    repeats = args.repeats or (1 if args.cpu else 10)

    batch = fixed_batch(n_poses, n_pixels, args.pts, device)
    field = build_field(device, args.checkpoint)
    results = check_precisions(field, batch, repeats, args.chunk_points)
    n_trials, forward_passes = grid_workload(args.grid)
    # The paper's smallest trial (5 poses x 100 pixels) alone in a forward pass: what no batching gives.
    (unbatched,) = check_precisions(field, fixed_batch(5, 100, args.pts, device), repeats, args.chunk_points,
                                    precisions=("fp32",))
    print(f"device: {describe_device(device)}")
    print(f"field: NeRFMLP, {'checkpoint ' + args.checkpoint if args.checkpoint else 'random weights (seed 0)'}; "
          f"batch: {n_poses} poses x {n_pixels} pixels x {args.pts} pts = {n_poses * n_pixels * args.pts:,} "
          f"points, {repeats} timed renders per precision")
    print(report(results, n_trials, forward_passes))
    print(f"unbatched: one 5 poses x 100 pixels x {args.pts} pts trial per forward pass renders "
          f"{unbatched.points_per_second:.3e} points/s in fp32 "
          f"({forward_passes / unbatched.points_per_second / 3600:,.1f} h for the full grid)")


if __name__ == "__main__":
    main()
