"""Per-trial scheduling overhead of the orchestrator against Ray Tune, on no-op trials.

Both run in one local Ray on 127.0.0.1 with the same number of 1-CPU worker slots: Ray Tune's
``grid_search`` over no-op function trainables (``reuse_actors=True``, its fastest setting), and
the orchestrator's Scheduler (an actor per slot, ``trials_per_call`` trials per call) over the
same no-op trials. Each runs N and 4N trials; it prints the wall time per trial of the 4N run
(start-up included) and the marginal time per trial, (T(4N) - T(N)) / 3N, which leaves out the
fixed start-up (Tune's set-up, the actors' start), and the ratios. The orchestrator also runs
40N trials, for a steadier marginal figure (T(40N) - T(N)) / 39N.

    python benchmarks/bench_scheduling.py [--trials 100] [--quickstart]

``--quickstart`` also runs ``experiments/quickstart.yaml`` end to end twice into a fresh temporary
results folder (the first launch renders the procedural scene into a fresh models cache, the
second reuses it) and prints trials per minute of each.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import ray

from orchestrator.placement import Pending, Scheduler
from orchestrator.runner import NoopRunner

REPO = Path(__file__).resolve().parents[1]


def orchestrator_seconds(n_trials: int, workers: int, trials_per_call: int) -> tuple[float, float]:
    """(wall seconds of the whole run, seconds from the first outcome to the last)."""
    scheduler = Scheduler(NoopRunner(), {"noop": {"key": "noop"}}, num_cpus=1, workers=workers,
                          trials_per_call=trials_per_call, max_retries=0)
    trials = [Pending(f"t{i}", "noop", {"i": i}) for i in range(n_trials)]
    done = []
    start = time.perf_counter()
    scheduler.run(trials, lambda pending, outcome: done.append((time.perf_counter(), outcome)))
    elapsed = time.perf_counter() - start
    assert len(done) == n_trials and all(o["status"] == "ok" for _, o in done)
    return elapsed, done[-1][0] - done[0][0]


def noop_trainable(config):
    return {"score": config["i"]}


def tune_seconds(n_trials: int, workers: int, storage: str) -> float:
    from ray import tune

    tuner = tune.Tuner(
        tune.with_resources(noop_trainable, {"cpu": 1}),
        param_space={"i": tune.grid_search(list(range(n_trials)))},
        tune_config=tune.TuneConfig(max_concurrent_trials=workers, reuse_actors=True),
        run_config=tune.RunConfig(storage_path=storage, name="noop", verbose=0),
    )
    start = time.perf_counter()
    results = tuner.fit()
    elapsed = time.perf_counter() - start
    assert len(results) == n_trials and not results.errors
    return elapsed


def quickstart_rate(results: str, models: str) -> tuple[float, int]:
    """(wall seconds of one launch as the launch reports it, trials it ran)."""
    out = subprocess.run([sys.executable, "-m", "orchestrator.launch", "experiments/quickstart.yaml",
                          "--results", results, "--models", models, "--no-progress", "--no-aggregate"],
                         cwd=REPO, capture_output=True, text=True, check=True)
    match = re.search(r"done in ([\d.]+) s: this launch ran (\d+) trials", out.stdout)
    return float(match.group(1)), int(match.group(2))


def per_trial(times: dict[int, float], n: int, m: int) -> tuple[float, float]:
    """(ms per trial of the 4N run, marginal ms per trial between N and M trials)."""
    return 1000 * times[4 * n] / (4 * n), 1000 * (times[m] - times[n]) / (m - n)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=100, help="N: both run N and 4N no-op trials")
    parser.add_argument("--workers", type=int, default=2, help="1-CPU worker slots")
    parser.add_argument("--quickstart", action="store_true", help="also time the quickstart grid end to end")
    args = parser.parse_args()
    n = args.trials
    print(f"machine: {os.cpu_count()} CPUs; {args.workers} worker slots; Ray {ray.__version__}; N = {n}")
    ray.init(address="local", num_cpus=args.workers, include_dashboard=False, _node_ip_address="127.0.0.1",
             log_to_driver=False)
    with tempfile.TemporaryDirectory() as storage:
        times = {k: tune_seconds(k, args.workers, storage) for k in (n, 4 * n)}
    tune_total, tune_marginal = per_trial(times, n, 4 * n)
    print(f"Ray Tune grid_search: {n} trials {times[n]:.2f} s, {4 * n} trials {times[4 * n]:.2f} s: "
          f"{tune_total:.1f} ms/trial, marginal {tune_marginal:.2f} ms/trial")
    for per_call in (1, 4, 16):
        runs = {k: orchestrator_seconds(k, args.workers, per_call) for k in (n, 4 * n, 40 * n)}
        times = {k: wall for k, (wall, _) in runs.items()}
        total, marginal = per_trial(times, n, 40 * n)
        steady = 1000 * runs[40 * n][1] / (40 * n - 1)
        print(f"orchestrator, trials_per_call={per_call}: {n} trials {times[n]:.2f} s, {4 * n} trials "
              f"{times[4 * n]:.2f} s, {40 * n} trials {times[40 * n]:.2f} s: {total:.2f} ms/trial, "
              f"marginal {marginal:.3f} ms/trial, steady (first to last outcome of {40 * n}) {steady:.3f} ms/trial; "
              f"Tune / orchestrator: {tune_total / total:.1f}x per trial, {tune_marginal / steady:.0f}x "
              "Tune's marginal over the steady figure")
    ray.shutdown()
    if args.quickstart:
        with tempfile.TemporaryDirectory() as tmp:
            for label in ("fresh models cache", "cached procedural scene"):
                seconds, count = quickstart_rate(f"{tmp}/results-{label[:5]}", f"{tmp}/models")
                print(f"quickstart ({label}): {count} trials in {seconds:.1f} s = {60 * count / seconds:.1f} trials/min")


if __name__ == "__main__":
    main()
