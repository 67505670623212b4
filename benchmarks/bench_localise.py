"""Localisation accuracy and cost per sampler: the procedural scene's convergence check, and lego.

Default (the procedural scene's exact field: the convergence check): 100 poses, 1000 pixels, 32 pts,
20 iterations, 5 seeds, all six samplers, pixel mode. rand and MSERrand should reach a median
error under 3%.

    python benchmarks/bench_localise.py                                   # procedural, exact field
    python benchmarks/bench_localise.py --dataset lego --data-root DATA --checkpoint field.pt \\
        --samplers MSERrand ORB --poses 45 --pixels 100 --pts 16 --seeds 10

``--batch K`` instead times the same trials one by one and K at a time in ``run_trials_batched``
(CPU time, alternating, two rounds) and checks that the outcomes are the same.

Prints one line per trial and a summary per sampler (median and mean final error, TE, RE, forward
passes, wall time per trial); ``--json`` saves every trial's result.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from nerfloc_core.localise import TrialConfig, load_trial_dataset, run_trial, run_trials_batched
from nerfloc_core.localise.samplers import SAMPLERS
from orchestrator.report.order import PAPER_ORDER



def load_field(args, dataset):
    if args.checkpoint:
        from nerfloc_core.fields.io import load_field as load

        return load(args.checkpoint, device="cpu")[0]
    from nerfloc_core.datasets.procedural import exact_field

    return exact_field(dataset)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data-root", default=None)
    parser.add_argument("--dataset", default="procedural")
    parser.add_argument("--checkpoint", default=None, help="trained field (default: the procedural exact field)")
    parser.add_argument("--samplers", nargs="+", default=PAPER_ORDER["sampler"], choices=sorted(SAMPLERS))
    parser.add_argument("--mode", default="pixel")
    parser.add_argument("--poses", type=int, default=100)
    parser.add_argument("--pixels", type=int, default=1000)
    parser.add_argument("--pts", type=int, default=32)
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest on a busy 2-core box)")
    parser.add_argument("--batch", type=int, default=1, help="compare one-by-one with K trials per batched run")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    start = time.perf_counter()
    dataset = load_trial_dataset(args.dataset, data_root=args.data_root)
    field = load_field(args, dataset)
    print(f"{args.dataset}: {dataset.camera.width}x{dataset.camera.height}, loaded in "
          f"{time.perf_counter() - start:.0f} s; {args.poses} poses x {args.pixels} pixels x {args.pts} pts x "
          f"{args.iterations} iterations, {args.mode} mode, seeds 0..{args.seeds - 1}", flush=True)
    if args.batch > 1:
        return compare_batched(args, field, dataset)
    results = {}
    for sampler in args.samplers:
        results[sampler] = []
        for seed in range(args.seeds):
            config = TrialConfig(dataset=args.dataset, sampler=sampler, mode=args.mode, n_poses=args.poses,
                                 n_pixels=args.pixels, n_pts=args.pts, iterations=args.iterations, seed=seed)
            result = run_trial(config, field, dataset)
            results[sampler].append(result)
            print(f"  {sampler:>8} seed {seed} view {result.query_view:>2}: error {result.error_pct:6.2f}%  "
                  f"TE {result.translation_error_pct:6.2f}%  RE {result.rotation_error_pct:6.2f}%  "
                  f"{result.n_pixels_rendered} px  {result.wall_seconds:6.1f} s", flush=True)
    print(f"\n{'sampler':>8} | median error | mean error | median TE | median RE | forward passes | wall s/trial")
    for sampler, trials in results.items():
        median = lambda key: statistics.median(getattr(t, key) for t in trials)
        print(f"{sampler:>8} | {median('error_pct'):11.2f}% | {statistics.mean(t.error_pct for t in trials):9.2f}% | "
              f"{median('translation_error_pct'):8.2f}% | {median('rotation_error_pct'):8.2f}% | "
              f"{trials[0].forward_passes:14,} | {statistics.mean(t.wall_seconds for t in trials):.1f}")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({s: [t.to_dict() for t in trials] for s, trials in results.items()}, handle)


def compare_batched(args, field, dataset, rounds: int = 2) -> None:
    """CPU time of the trials one by one and ``args.batch`` at a time, alternately for ``rounds``
    rounds (CPU time of this thread: steadier than wall time on a shared machine); results must
    be identical."""
    configs = [TrialConfig(dataset=args.dataset, sampler=sampler, mode=args.mode, n_poses=args.poses,
                           n_pixels=args.pixels, n_pts=args.pts, iterations=args.iterations, seed=seed)
               for sampler in args.samplers for seed in range(args.seeds)]
    run_trial(configs[0], field, dataset)  # warm-up: weight packing, detection caches
    ratios, same = [], True
    for _ in range(rounds):
        start = time.thread_time()
        alone = [run_trial(config, field, dataset) for config in configs]
        one_by_one = time.thread_time() - start
        start = time.thread_time()
        batched = [r for i in range(0, len(configs), args.batch)
                   for r in run_trials_batched(configs[i:i + args.batch], field, dataset)]
        together = time.thread_time() - start
        same = same and all(same_outcome(a, b) for a, b in zip(alone, batched))
        ratios.append(one_by_one / together)
        print(f"{len(configs)} trials: one by one {one_by_one:.1f} s, {args.batch} per batch {together:.1f} s "
              f"(x{ratios[-1]:.2f}) CPU time", flush=True)
    print(f"median speed-up of batching: x{statistics.median(ratios):.2f}; same outcomes: {same}")


def same_outcome(a, b, rtol: float = 1e-5) -> bool:
    """Equal poses and errors at every iteration; weights equal within ``rtol`` (a batched call's
    matrix products round differently in the last digits)."""
    da, db = a.to_dict(), b.to_dict()
    weight = lambda it: it["best_weight"]
    strip = lambda d: {k: v for k, v in d.items() if k not in ("wall_seconds", "iterations")}
    iterations = [({k: v for k, v in x.items() if k != "best_weight"}, {k: v for k, v in y.items() if k != "best_weight"})
                  for x, y in zip(da["iterations"], db["iterations"])]
    close = all(abs(weight(x) - weight(y)) <= rtol * abs(weight(x)) for x, y in zip(da["iterations"], db["iterations"]))
    return strip(da) == strip(db) and all(x == y for x, y in iterations) and close


if __name__ == "__main__":
    main()
