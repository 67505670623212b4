"""The dry run: what a launch would do, and how long its remaining trials will take.

A trial's time is close to linear in its forward passes: ``seconds = a_d + b_d * forward_passes``
per dataset d (the scene decides how many samples are empty space; detection, resampling and
bookkeeping are the intercept), fitted on the dataset's finished ok trials in the results location
(at least MIN_FINISHED, of sizes spanning MIN_SPAN and reaching the trials left), else on calibration trials of the grid run now by
the launch's own Ray workers (``TrialWorker`` actors, as many as the launch would start, sharing the
CPU as its workers do). The lines are summed over the trials not yet done and divided by the worker
slots; a calibration adds the seconds it spent beyond its trials' lines (starting Ray and the
workers, loading scenes, compiling, detecting), which a launch pays as well. The calibration's
outcomes are recorded as a launch records them (Parquet, and MLflow where the launch logs to it,
into a temporary location and sqlite store), so its trials share the CPU with the driver's
recording as a launch's do: on two cores with two workers that recording took a fifth of a
launch's time (BENCHMARKS.md, "The dry-run estimate"). A tracking trial's line is per frame. A
dataset whose data is missing or whose field is not trained yet is named, not timed.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd
import ray

from nerfloc_core.render.compiling import COMPILE_ENV, compile_policy
from nerfloc_core.logs import log
from orchestrator.fields_cache import needs_training, scene_for
from orchestrator.grid import Grid, TrialSpec
from orchestrator.placement import Pending, Scheduler
from orchestrator.recorder import Recorder, scratch_recorder
from orchestrator.runner import LocaliseRunner, TrackRunner
from orchestrator.scene import Scene
from orchestrator.storage import ResultStore

MIN_FINISHED = 10
# Finished trials give a line only where their sizes span this factor and reach the largest trial left within
# it: Table 2's pixel and patch trials (1.44e6 and 1.43e6 forward passes) fitted a line that put a reduced grid
# at 0.36 h, and fern's cost per forward pass rises 1.5x from 3e6 to 1.4e7 (BENCHMARKS.md, "The dry-run estimate").
MIN_SPAN = 2.0
# Forward passes of the larger calibration trials: a trial's cost per forward pass still grows above 5e6
# (BENCHMARKS.md, "The dry-run estimate": lines through 5e6 put 108 lego trials at 0.77, through 2e7 at 0.86).
CALIBRATION_POINTS = 2e7
WARM_UP = "warm-up~"  # the id prefix of a calibration call's warm-up trials


@dataclass(frozen=True)
class TrialCost:
    """seconds = intercept + slope * forward_passes, and where the line came from."""

    intercept: float
    slope: float
    source: str

    def seconds(self, forward_passes) -> np.ndarray:
        return self.intercept + self.slope * np.asarray(forward_passes, float)


def fit_cost(forward_passes, seconds, source: str) -> TrialCost:
    """Least-squares line through (forward_passes, seconds) (n,), both >= 0; the intercept is
    floored at 0 and the slope at 0 (a line fitted on noisy times can tilt)."""
    x, y = np.asarray(forward_passes, float), np.asarray(seconds, float)
    if len(set(x)) < 2:  # one size: through the origin
        return TrialCost(0.0, float(y.sum() / x.sum()), source)
    slope, intercept = np.polyfit(x, y, 1)
    if slope <= 0:  # times not growing with size: a constant per trial
        return TrialCost(float(y.mean()), 0.0, source)
    if intercept < 0:  # through the origin instead
        return TrialCost(0.0, float((x * y).sum() / (x * x).sum()), source)
    return TrialCost(float(intercept), float(slope), source)


def cost_from_finished(finished: pd.DataFrame, dataset: str, largest: float) -> TrialCost | None:
    """The line fitted on a dataset's finished ok trials (columns dataset, forward_passes,
    wall_seconds, optionally sequence_length), or None with fewer than MIN_FINISHED, or sizes
    spanning less than MIN_SPAN, or none within MIN_SPAN of ``largest`` (the largest trial left's
    forward passes, per frame)."""
    rows = finished[finished["dataset"] == dataset]
    frames = rows["sequence_length"].fillna(1) if "sequence_length" in rows else 1  # per frame of a tracking trial
    sizes = rows["forward_passes"] / frames
    if len(rows) < MIN_FINISHED or sizes.max() < MIN_SPAN * sizes.min() or MIN_SPAN * sizes.max() < largest:
        return None
    return fit_cost(sizes, rows["wall_seconds"] / frames, f"{len(rows):,} finished trials")


def calibration_groups(trials: list[TrialSpec], batch: int) -> list[list[TrialSpec]]:
    """Per sampler and mode, its smallest trial and its trial nearest CALIBRATION_POINTS forward
    passes (each costs differently per forward pass: on an object scene random pixels mostly see
    empty space, which is skipped, MSER's lie on the object), each with up to ``batch`` - 1 more
    trials of its size (other seeds, else itself again) so that a worker's call renders one size
    together as a launch's batches do; smallest groups first."""
    groups = []
    for kind in dict.fromkeys((t.params["sampler"], t.params["mode"]) for t in trials):
        own = sorted((t for t in trials if (t.params["sampler"], t.params["mode"]) == kind),
                     key=lambda t: t.forward_passes)
        nearest = min(own, key=lambda t: abs(np.log(t.forward_passes / CALIBRATION_POINTS)))
        for chosen in [own[0]] if nearest is own[0] else [own[0], nearest]:
            same = [t for t in own if t.forward_passes == chosen.forward_passes][:batch]
            groups.append([same[i % len(same)] for i in range(batch)])
    return sorted(groups, key=lambda group: group[0].forward_passes)


def calibrate(grid: Grid, scenes: dict[str, Scene], left: dict[str, list[TrialSpec]], slots: int,
              start_ray, mlflow: bool = False) -> tuple[dict[str, TrialCost | str], float]:
    """Run each of ``left``'s datasets' calibration groups on ``slots`` TrialWorker actors (``scenes``:
    name -> the worker's scene; ``start_ray()`` starts or joins Ray), each call a group after an
    unfitted one-iteration copy of it that pays what a launch's worker pays once (compiling, the views'
    detections), each outcome recorded as a launch records it (``mlflow``: to MLflow as well).
    Returns (name -> its line, or why there is none; the seconds beyond the lines)."""
    res = grid.resources
    batch = 1 if grid.sequence is not None else min(res.batch_trials, res.trials_per_call)
    runner = LocaliseRunner(batch) if grid.sequence is None else TrackRunner()
    specs, pending = {}, []  # "[warm-up~]dataset~group~copy" -> its trial; the calls' trials in order
    for name, trials in left.items():
        for g, group in enumerate(calibration_groups(trials, batch)):
            for warm_up in (True, False):
                ids = [f"{WARM_UP * warm_up}{name}~{g}~{i}" for i in range(batch)]
                specs.update(zip(ids, group))
                pending += [Pending(i, scenes[name].key, {**t.work, "iterations": 1} if warm_up else t.work)
                            for i, t in zip(ids, group)]
    outcomes, policy = {}, os.environ.get(COMPILE_ENV)
    if compile_policy() == "auto":  # a launch's workers compile after their first trials: these from the first call
        os.environ[COMPILE_ENV] = "always"  # (before Ray starts: its local workers inherit it)

    def finished(trial: Pending, outcome: dict, recorder: Recorder) -> None:
        outcomes[trial.trial_id] = outcome
        recorder.add(specs[trial.trial_id], trial, outcome)

    started = time.perf_counter()
    try:
        with scratch_recorder(grid, len(pending), mlflow) as recorder:
            start_ray()
            scheduler = Scheduler(runner, {s.key: s for s in scenes.values()}, res.num_cpus, res.num_gpus, slots,
                                  2 * batch, 0, res.stall_seconds)
            scheduler.run(pending, lambda trial, outcome: finished(trial, outcome, recorder))
            elapsed = time.perf_counter() - started
    finally:
        ray.shutdown()
        if policy is None:
            os.environ.pop(COMPILE_ENV, None)
        else:
            os.environ[COMPILE_ENV] = policy
    workers = scheduler.n_workers
    costs = calibration_costs(list(left), {i: t for i, t in specs.items() if not i.startswith(WARM_UP)}, outcomes,
                              workers)
    return costs, beyond_lines(elapsed, workers, costs, specs)


def beyond_lines(elapsed: float, workers: int, costs: dict[str, TrialCost | str], specs: dict[str, TrialSpec]) -> float:
    """The seconds of a calibration's wall time ``elapsed`` on ``workers`` beyond what its trials'
    lines give them (``specs``: id -> trial; a warm-up is one iteration of its trial)."""
    steady = 0.0
    for i, trial in specs.items():
        if isinstance(cost := costs[trial.dataset.name], TrialCost):
            share = 1 / trial.params["iterations"] if i.startswith(WARM_UP) else 1
            steady += float(cost.seconds(np.multiply(trial.frame_passes, share)).sum())
    return max(0.0, elapsed - steady / workers)


def calibration_costs(names: list[str], specs: dict[str, TrialSpec], outcomes: dict[str, dict],
                      workers: int) -> dict[str, TrialCost | str]:
    """Per dataset of ``names``, the line fitted on its calibration ``outcomes`` (id -> outcome; only
    the ids of ``specs``, id -> the trial timed), or why there is none."""
    costs = {}
    for name in names:
        mine = {i: o for i, o in outcomes.items() if i in specs and specs[i].dataset.name == name}
        kept = [i for i, o in mine.items() if o["status"] == "ok"]
        failed = [o["error_message"] for o in mine.values() if o["status"] != "ok"]
        if not kept:
            costs[name] = f"its calibration trials failed: {failed[0].splitlines()[0]}" if failed else "none came back"
            continue
        frames = [len(specs[i].frame_passes) for i in kept]  # a tracking trial's line is per frame
        costs[name] = fit_cost([specs[i].forward_passes / n for i, n in zip(kept, frames)],
                               [mine[i]["metrics"]["wall_seconds"] / n for i, n in zip(kept, frames)],
                               f"{len(kept)} calibration trials now on {workers} worker{'s' * (workers > 1)}")
    return costs


def estimate_lines(grid: Grid, left: dict[str, list[TrialSpec]], costs: dict[str, TrialCost | str], slots: int,
                   overhead: float) -> list[str]:
    """The estimate's lines for the trials ``left`` per dataset, from each dataset's line (or why
    it has none) and the seconds a launch spends outside its trials (``overhead``)."""
    if not any(left.values()):
        return ["  estimate: nothing left to run"]
    total, timed, parts, count = overhead, 0, [], sum(map(len, left.values()))
    for name, trials in left.items():
        cost = costs[name]
        if isinstance(cost, str):
            parts.append(f"    {name}: {len(trials):,} trials, not timed ({cost})")
            continue
        seconds = float(sum(cost.seconds(t.frame_passes).sum() for t in trials))
        total, timed = total + seconds / slots, timed + len(trials)
        parts.append(f"    {name}: {len(trials):,} trials, {cost.intercept:.2f} s + {cost.slope * 1e6:.3f} s per "
                     f"million forward passes ({cost.source}) -> {seconds / 3600:.2f} h ({seconds:,.0f} s) of one "
                     "worker")
    if not timed:
        return ["  estimate: none (no dataset can be timed here):", *parts]
    unit = "trial" if grid.sequence is None else "frame of a tracked sequence"
    which = f"{timed:,} trials left" + (f" that can be timed, of {count:,}" if timed < count else "")
    start = f"; plus {overhead:,.0f} s to start Ray and the workers, load the scenes and warm up, measured now" \
        if overhead else ""
    return [f"  estimate: {total / 3600:.2f} h ({total:,.0f} s) on {slots} worker{'s' * (slots > 1)} for the {which} "
            f"(seconds per {unit} = a + b x forward passes, per dataset{start}):", *parts]


def dry_run(plan, workers: int | None, skip_missing: bool, start_ray, mlflow: bool = True) -> str:
    """The dry run's report of ``plan`` (orchestrator.plan.Plan): the trials, forward passes,
    fields to train, data, results, and the estimate; ``start_ray()`` starts or joins Ray, called
    only where a dataset must be calibrated; ``mlflow``: the launch would log to MLflow (with the
    grid's mlflow.enabled)."""
    grid, cpus = plan.grid, os.cpu_count() or 1
    slots = workers or grid.resources.workers or max(1, min(int(cpus / grid.resources.num_cpus), cpus))
    recorded = ResultStore(plan.results).trials()  # one read: what a relaunch skips, and the finished trials to fit
    done = set(recorded["trial_id"]) & {t.trial_id for t in plan.trials} if len(recorded) else set()
    scenes = {d.name: scene_for(grid, d, plan.data_root, plan.models) for d in grid.datasets}
    untrained = [name for name, scene in scenes.items() if name not in plan.missing and needs_training(scene)]
    left = {name: [t for t in plan.trials if t.dataset.name == name and t.trial_id not in done] for name in scenes}
    left = {name: rows for name, rows in left.items() if rows and not (skip_missing and name in plan.missing)}
    finished = recorded[recorded["status"] == "ok"] if len(recorded) else recorded
    why = {**dict.fromkeys(untrained, "its field is not trained yet: the launch's fields stage trains it first"),
           **dict.fromkeys(plan.missing, "its data is missing")}  # a dataset with no line of finished trials
    costs = {name: cost_from_finished(finished, name, max(max(t.frame_passes) for t in left[name])) or why.get(name)
             for name in left}
    to_time, overhead = {name: left[name] for name in left if costs[name] is None}, 0.0
    if to_time:
        log.info(f"dry run: timing {', '.join(to_time)} (calibration trials on {slots} worker(s)) ...")
        calibrated, overhead = calibrate(grid, scenes, to_time, slots, start_ray, mlflow and grid.mlflow.enabled)
        costs.update(calibrated)
    return "\n".join(plan.lines(len(done), untrained) + estimate_lines(grid, left, costs, slots, overhead))
