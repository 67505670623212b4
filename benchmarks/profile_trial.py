"""Where a paper-setting trial spends its time, stage by stage.

Figures: BENCHMARKS.md, "A paper-setting trial per scene".

Wraps the functions a trial calls with timers that count each stage's own (exclusive) time, runs
the trial a few times on one thread and prints the share of each stage:

    python benchmarks/profile_trial.py --data-root ../shared/datasets --dataset lego \\
        --checkpoint models/lego-<key>/field.pt [--poses 45 --pixels 100 --pts 16 --repeats 3]

Stages: pixel rays, render space (view directions, NDC), sample points (depths and positions),
density lookup (grid query and activation), colour (feature lookup, direction encoding, MLP),
compositing, likelihood, resampler, pixel sampler, metrics; "other" is the rest (Python, the
trial's bookkeeping).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import time
from collections import defaultdict

import torch

from nerfloc_core.fields.io import load_field
from nerfloc_core.localise import TrialConfig, load_trial_dataset, run_trial

# (module, attribute, stage); a method is "module:Class.method".
STAGES = [
    ("nerfloc_core.render.renderer", "pixel_rays", "pixel rays"),
    ("nerfloc_core.render.renderer", "render_space", "render space (NDC)"),
    ("nerfloc_core.render.compositing", "render_samples", "sample points, scatter"),
    ("nerfloc_core.render.compositing", "sample_depths", "sample points, scatter"),
    ("nerfloc_core.render.compositing", "composite", "compositing"),
    ("nerfloc_core.render.native.grid_render", "render_rays", "field: native render (points, lookup, MLP, compositing)"),
    ("nerfloc_core.fields.grid", "GridField.forward", "field: masks and scatter"),
    ("nerfloc_core.fields.grid", "density_and_features", "field: density + features lookup"),
    ("nerfloc_core.fields.grid", "colour_on_rays", "field: colour MLP"),
    ("nerfloc_core.fields.grid", "GridField.colour", "field: colour MLP"),
    ("nerfloc_core.fields.grid", "GridField.sample", "field: grid_sample lookup"),
    ("nerfloc_core.render.occupancy", "OccupancyGrid.samples", "occupancy test"),
    ("nerfloc_core.fields.nerf_mlp", "NeRFMLP.forward", "field: NeRF MLP"),
    ("nerfloc_core.localise.algorithm", "average_error", "likelihood"),
    ("nerfloc_core.localise.algorithm", "likelihood_weights", "likelihood"),
    ("nerfloc_core.localise.algorithm", "cem", "resampler"),
    ("nerfloc_core.localise.algorithm", "pick_and_perturb", "resampler"),
    ("nerfloc_core.localise.algorithm", "make_sampler", "pixel sampler"),
    ("nerfloc_core.localise.algorithm", "iteration_record", "metrics"),
]


class StageTimer:
    """Exclusive time per stage: a wrapped call's time minus that of the wrapped calls inside it."""

    def __init__(self):
        self.seconds = defaultdict(float)
        self.stack: list[float] = []  # inner time accumulated per open call

    def wrap(self, function, stage):
        @functools.wraps(function)
        def timed(*args, **kwargs):
            self.stack.append(0.0)
            start = time.perf_counter()
            try:
                result = function(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - start
                inner = self.stack.pop()
                self.seconds[stage] += elapsed - inner
                if self.stack:
                    self.stack[-1] += elapsed
            if callable(result) and stage == "pixel sampler":  # make_sampler returns the draw function
                return self.wrap(result, stage)
            return result

        return timed

    def install(self):
        for module_name, attribute, stage in STAGES:
            module = importlib.import_module(module_name)
            owner, name = module, attribute
            if "." in attribute:
                class_name, name = attribute.split(".")
                owner = getattr(module, class_name)
            if hasattr(owner, name):
                setattr(owner, name, self.wrap(getattr(owner, name), stage))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data-root", default=None)
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--sampler", default="MSERrand")
    parser.add_argument("--poses", type=int, default=45)
    parser.add_argument("--pixels", type=int, default=100)
    parser.add_argument("--pts", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    dataset = load_trial_dataset(args.dataset, data_root=args.data_root)
    field = load_field(args.checkpoint, device="cpu")[0]
    config = TrialConfig(dataset=args.dataset, sampler=args.sampler, n_poses=args.poses, n_pixels=args.pixels,
                         n_pts=args.pts)
    run_trial(config, field, dataset)  # warm-up: weight packing, occupancy, the view's detected pool
    timer = StageTimer()
    timer.install()
    start = time.perf_counter()
    for _ in range(args.repeats):  # the same view each time, as a grid's trials of one seed share it
        result = run_trial(config, field, dataset)
    total = (time.perf_counter() - start) / args.repeats
    points = result.forward_passes
    print(f"{args.dataset} {args.sampler}: {args.poses} poses x {args.pixels} px x {args.pts} pts x "
          f"{config.iterations} iterations = {points / 1e6:.2f} M points; {total:.3f} s a trial "
          f"({points / total / 1e6:.2f} M points/s, {args.threads} thread)")
    print(f"{'stage':<32} {'s/trial':>8} {'share':>6}")
    timed = 0.0
    for stage, seconds in sorted(timer.seconds.items(), key=lambda item: -item[1]):
        per_trial = seconds / args.repeats
        timed += per_trial
        print(f"{stage:<32} {per_trial:8.3f} {per_trial / total:6.1%}")
    print(f"{'other (Python, bookkeeping)':<32} {total - timed:8.3f} {(total - timed) / total:6.1%}")


if __name__ == "__main__":
    main()
