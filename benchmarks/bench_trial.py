"""Seconds per paper-setting trial, this checkout against a baseline checkout, in one run.

    git worktree add /tmp/base <commit>          # the code to compare against
    python benchmarks/bench_trial.py --data-root ../shared/datasets --dataset fern \\
        --checkpoint models/fern-<key>/field.pt --baseline /tmp/base [--rounds 3] [--baseline-env NERFLOC_NATIVE=off]

Each round times both trees alternately (each in a fresh process on one thread: the paper's
Table 2 setting, 45 poses x 100 px x 16 pts x 20 iterations, every sampler in ``--samplers``,
one seed, so the query view is the same, as in a grid's trials of one seed) and prints the
median seconds per trial (the trial thread's CPU time unless ``--clock wall``: on a shared
machine CPU time is far steadier) and the ratio baseline / current. It also prints the largest
difference in final error between the two trees' trials (the same trial must give the same
outcome).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
TIMER = r"""
import json, sys, time, torch
from nerfloc_core.fields.io import load_field
from nerfloc_core.localise import TrialConfig, load_trial_dataset, run_trial
args = json.loads(sys.argv[1])
torch.set_num_threads(1)
dataset = load_trial_dataset(args["dataset"], data_root=args["data_root"])
field = load_field(args["checkpoint"], device="cpu")[0]
out = {}
for sampler in args["samplers"]:
    config = TrialConfig(dataset=args["dataset"], sampler=sampler, mode=args["mode"], n_poses=args["poses"],
                         n_pixels=args["pixels"], n_pts=args["pts"], seed=args["seed"])
    run_trial(config, field, dataset)  # warm-up
    seconds, result = [], None
    for _ in range(args["repeats"]):
        clock = time.thread_time if args["clock"] == "cpu" else time.perf_counter
        start = clock()
        result = run_trial(config, field, dataset)
        seconds.append(clock() - start)
    out[sampler] = {"seconds": seconds, "error_pct": result.error_pct,
                    "points_evaluated": getattr(result, "points_evaluated", result.forward_passes),
                    "forward_passes": result.forward_passes}
print("RESULT" + json.dumps(out))
"""


def time_tree(tree: str, settings: dict, extra_env: dict[str, str]) -> dict:
    env = {**os.environ, "PYTHONPATH": tree, "OMP_NUM_THREADS": "1", "NERFLOC_COMPILE": settings["compile"]} | extra_env
    done = subprocess.run([sys.executable, "-c", TIMER, json.dumps(settings)], env=env, cwd=tree,
                          capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"the trials in {tree} failed:\n{done.stderr[-2000:]}")
    line = next(line for line in done.stdout.splitlines() if line.startswith("RESULT"))
    return json.loads(line[len("RESULT"):])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data-root", required=True)
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--baseline", help="another checkout to compare against (its root folder)")
    parser.add_argument("--baseline-env", action="append", default=[], metavar="NAME=VALUE",
                        help="an environment variable for the baseline's processes alone, e.g. NERFLOC_NATIVE=off "
                             "to time its torch path (repeatable)")
    parser.add_argument("--samplers", nargs="+", default=["MSERrand", "rand", "ORB"])
    parser.add_argument("--mode", default="pixel")
    parser.add_argument("--poses", type=int, default=45)
    parser.add_argument("--pixels", type=int, default=100)
    parser.add_argument("--pts", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--compile", choices=["always", "never", "auto"], default="always",
                        help="$NERFLOC_COMPILE for both trees (trees before it ignore it): always times a worker's "
                             "steady state, the compile falling in the warm-up trial")
    parser.add_argument("--clock", choices=["cpu", "wall"], default="cpu",
                        help="cpu: the trial thread's CPU time (steadier on a loaded machine); wall: elapsed time")
    args = parser.parse_args()
    if args.baseline_env and (not args.baseline or any("=" not in item for item in args.baseline_env)):
        parser.error("--baseline-env takes NAME=VALUE and needs --baseline")
    baseline_env = dict(item.split("=", 1) for item in args.baseline_env)
    settings = {k: getattr(args, k) for k in ("dataset", "samplers", "mode", "poses", "pixels", "pts", "seed", "clock",
                                              "repeats", "compile")}
    settings |= {"data_root": str(Path(args.data_root).resolve()), "checkpoint": str(Path(args.checkpoint).resolve())}
    trees = {"current": str(HERE)} | ({"baseline": str(Path(args.baseline).resolve())} if args.baseline else {})
    seconds = {name: [] for name in trees}
    outcomes = {}
    for round_ in range(args.rounds):
        for name, tree in trees.items():
            result = time_tree(tree, settings, baseline_env if name == "baseline" else {})
            outcomes[name] = result
            trial = statistics.median(s for r in result.values() for s in r["seconds"])
            seconds[name].append(trial)
            print(f"round {round_ + 1} {name:>8}: {trial:.3f} s/trial (median over {args.samplers})", flush=True)
    current = outcomes["current"]
    evaluated = sum(r["points_evaluated"] for r in current.values()) / sum(r["forward_passes"] for r in current.values())
    print(f"\n{args.dataset}, {args.mode}, {args.poses} poses x {args.pixels} px x {args.pts} pts x 20 iterations, "
          f"1 thread; points evaluated / forward passes: {evaluated:.3f}")
    for name in trees:
        print(f"{name:>8}: median {statistics.median(seconds[name]):.3f} s/trial over {args.rounds} rounds")
    if "baseline" in trees:
        ratios = [b / c for b, c in zip(seconds["baseline"], seconds["current"])]
        print(f"speed-up baseline/current per round: {', '.join(f'{r:.2f}' for r in ratios)}; "
              f"median {statistics.median(ratios):.2f}x")
        differences = [abs(current[s]["error_pct"] - outcomes["baseline"][s]["error_pct"]) for s in current]
        print(f"largest |final error difference| between the trees: {max(differences):.3g} percentage points")


if __name__ == "__main__":
    main()
