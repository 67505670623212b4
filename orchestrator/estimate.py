"""How long a grid's remaining trials will take: the dry run's estimate.

A trial's time is close to linear in its forward passes, with a per-dataset slope (the scene
decides how many samples are empty space) and intercept (detection, resampling, bookkeeping)::

    seconds(trial) = a_d + b_d * forward_passes

fitted per dataset by least squares on, in order of preference,

1. the dataset's finished trials in the results location (``wall_seconds`` as the launch measured
   them, so under a launch's own conditions), when there are at least MIN_FINISHED with two or
   more distinct sizes;
2. calibration trials of the grid's own run now on one thread, with the dataset's trained field:
   per sampler and mode, its smallest trial and the one nearest CALIBRATION_POINTS forward passes;
   for a launch on this machine with more than one worker, beside as many other processes running
   the same trials (:func:`busy_cores`), since a launch's workers share the CPU's caches and memory;

and summed over the trials not yet done, divided by the worker slots. A tracking trial is a
localisation per frame (``TrialSpec.frame_passes``): the line is per frame, its seconds summed over
the frames (a path's rendering is not counted). Datasets with neither
(missing data, a field not trained yet) are timed from a synthetic render (the launch's older
estimate, ``points_per_second``), and the line says so.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import queue
import signal
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from orchestrator.grid import Grid, TrialSpec, train_settings

MIN_FINISHED = 10
PR_SET_PDEATHSIG = 1  # linux/prctl.h
MAX_BUSY = 15  # at most this many busy processes beside a calibration (a dry run stays light on big machines)
# Forward passes of the larger calibration trials (2-7 s each on a CPU). A trial's cost per forward
# pass still grows above 5e6 (BENCHMARKS.md, "The dry-run estimate"): lines through 5e6 put a lego
# seed's 108 trials at N_poses 45 at 0.77 of their measured time, through 2e7 at 0.86.
CALIBRATION_POINTS = 2e7


@dataclass(frozen=True)
class TrialCost:
    """seconds = intercept + slope * forward_passes, and where the line came from."""

    intercept: float
    slope: float
    source: str

    def seconds(self, forward_passes: np.ndarray) -> np.ndarray:
        return self.intercept + self.slope * np.asarray(forward_passes, float)


def fit_cost(forward_passes, seconds, source: str) -> TrialCost:
    """Least-squares line through (forward_passes, seconds) (n,), both >= 0; the intercept is
    floored at 0 and the slope at a tiny positive value (a line fitted on noisy times can tilt)."""
    x, y = np.asarray(forward_passes, float), np.asarray(seconds, float)
    slope, intercept = np.polyfit(x, y, 1)
    if slope <= 0:  # times not growing with size: a constant per trial
        return TrialCost(float(y.mean()), 0.0, source)
    if intercept < 0:  # through the origin instead
        return TrialCost(0.0, float((x * y).sum() / (x * x).sum()), source)
    return TrialCost(float(intercept), float(slope), source)


def cost_from_finished(finished: pd.DataFrame, dataset: str) -> TrialCost | None:
    """The line fitted on a dataset's finished ok trials (columns dataset, forward_passes,
    wall_seconds), or None with fewer than MIN_FINISHED or a single size."""
    rows = finished[finished["dataset"] == dataset]
    if len(rows) < MIN_FINISHED or rows["forward_passes"].nunique() < 2:
        return None
    frames = rows["sequence_length"].fillna(1) if "sequence_length" in rows else 1  # per frame of a tracking trial
    return fit_cost(rows["forward_passes"] / frames, rows["wall_seconds"] / frames, f"{len(rows):,} finished trials")


def calibration_trials(trials: list[TrialSpec]) -> list[TrialSpec]:
    """Per sampler and mode, a dataset's smallest trial and its trial nearest CALIBRATION_POINTS
    forward passes (each costs differently per forward pass and per trial: on an object scene random
    pixels mostly see empty space, which is skipped, MSER's lie on the object)."""
    chosen = []
    for kind in dict.fromkeys((t.params["sampler"], t.params["mode"]) for t in trials):
        own = sorted((t for t in trials if (t.params["sampler"], t.params["mode"]) == kind), key=lambda t: t.forward_passes)
        nearest = min(own, key=lambda t: abs(np.log(t.forward_passes / CALIBRATION_POINTS)))
        chosen += [own[0]] if nearest is own[0] else [own[0], nearest]
    return chosen


def calibration_device(num_gpus: float) -> str:
    """Where the dry run times its calibration trials: on the GPU where the grid gives its trials
    one (``resources.num_gpus``) and this machine has CUDA, else on the CPU."""
    import torch

    return "cuda" if num_gpus > 0 and torch.cuda.is_available() else "cpu"


def cost_from_calibration(trials: list[TrialSpec], field, dataset) -> TrialCost:
    """Time the calibration trials now, one thread (after one warm-up trial of the smallest), with
    the kernels a worker runs after its first trials (:func:`nerfloc_core.render.compiling.steady_state`:
    compiled, the warm-up pays the compile)."""
    import torch

    from nerfloc_core.render.compiling import steady_state
    from nerfloc_core.localise import run_trial
    from orchestrator.runner import query_views

    chosen = calibration_trials(trials)
    query_views(dataset, [trial.config for trial in chosen])  # a lazily rendered view is no trial's time
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with steady_state():
            run_trial(chosen[0].config, field, dataset)  # warm-up: compile, weight packing, caches
            seconds = []
            for trial in chosen:
                start = time.perf_counter()
                run_trial(trial.config, field, dataset)
                seconds.append(time.perf_counter() - start)
    finally:
        torch.set_num_threads(threads)
    sizes = [t.frame_passes[-1] for t in chosen]  # the trial's config: one localisation (a tracking trial's later frame)
    if len(set(sizes)) == 1:
        return TrialCost(0.0, sum(seconds) / sum(sizes), f"{len(chosen)} calibration trial(s) now")
    return fit_cost(sizes, seconds, f"{len(chosen)} calibration trials now")


@contextlib.contextmanager
def busy_cores(processes: int, scene: dict, trials: list[TrialSpec], ready_timeout: float = 180.0):
    """While the block runs, ``processes`` other processes run ``trials`` of ``scene`` (a worker's
    plain-data scene, :mod:`orchestrator.runner`) over and over on one thread each, as a launch's
    other workers would beside the one being timed; the block starts once each has finished its
    first trial (or after ``ready_timeout`` seconds). They are stopped, by PID, when it ends."""
    if processes <= 0:
        yield
        return
    context = multiprocessing.get_context("spawn")
    ready = context.Queue()
    workers = [context.Process(target=keep_running, args=(scene, [t.params for t in trials], ready), daemon=True)
               for _ in range(processes)]
    for worker in workers:
        worker.start()
    try:
        wait_until_ready(workers, ready, ready_timeout)
        yield
    finally:
        for worker in workers:
            worker.terminate()
        for worker in workers:
            worker.join(timeout=10)


def wait_until_ready(workers: list, ready, timeout: float) -> None:
    """Until every one of ``workers`` has said it is ready (or failed), none of them is alive any
    more, or ``timeout`` seconds have passed: a slow or failed one only leaves the timing quieter."""
    deadline, waiting = time.monotonic() + timeout, len(workers)
    while waiting and time.monotonic() < deadline:
        try:
            ready.get(timeout=0.5)
            waiting -= 1
        except queue.Empty:
            if not any(worker.is_alive() for worker in workers):
                return


def keep_running(scene: dict, trials: list[dict], ready) -> None:
    """:func:`busy_cores`'s process: the scene's trials (TrialConfig kwargs) in a loop, compiled as
    a worker's, saying ``ready`` after the first (or when it fails, so that nobody waits for it)."""
    import torch

    from nerfloc_core.render.compiling import steady_state
    from nerfloc_core.localise import TrialConfig, run_trial
    from orchestrator.runner import load_scene_dataset, load_scene_field

    parent = die_with_parent()
    torch.set_num_threads(1)
    try:
        field, dataset = load_scene_field(scene, "cpu"), load_scene_dataset(scene)
        with steady_state():
            run_trial(TrialConfig(**trials[0]), field, dataset)
            ready.put(True)
            while os.getppid() == parent:  # where the parent-death signal is not there (not Linux)
                for params in trials:
                    run_trial(TrialConfig(**params), field, dataset)
    finally:  # reached only when a trial fails: terminate() ends the loop without it
        ready.put(False)


def die_with_parent() -> int:
    """Have this process killed when its parent ends, however it ends (a SIGKILLed dry run must
    not leave it spinning): Linux's ``PR_SET_PDEATHSIG``; exit now if the parent is already gone.
    Returns the parent's PID."""
    parent = multiprocessing.parent_process()
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass
    if parent is not None and os.getppid() != parent.pid:
        os._exit(0)
    return os.getppid()


def borrowed_cost(grid: Grid, spec, costs: dict) -> TrialCost | None:
    """For a dataset that cannot be timed (its data is not here, its field not trained): the
    line of the first timed dataset of its kind, said so: the same real-data format and the same
    field training settings (lego's for drums and chair, fern's for flower; the empty space
    differs from scene to scene). None without one."""
    for other in grid.datasets:
        if (other.format == spec.format != "procedural" and costs.get(other.name) is not None
                and train_settings(grid, other) == train_settings(grid, spec)):
            line = costs[other.name]
            return TrialCost(line.intercept, line.slope, f"{other.name}'s line: {spec.name} cannot be timed here")
    return None


def estimate_lines(grid: Grid, remaining: list[TrialSpec], finished: pd.DataFrame, slots: int,
                   calibrate, fallback_rate) -> list[str]:
    """The dry run's estimate lines for the ``remaining`` trials.

    finished: the results location's ok trials (dataset, forward_passes, wall_seconds);
    calibrate(dataset_spec, trials) -> TrialCost or None (the dataset cannot be run now; it then
    takes the line of a timed dataset of its kind, :func:`borrowed_cost`, else a synthetic render's);
    fallback_rate(dataset_spec) -> field queries per second of a synthetic render, or None.
    """
    if not remaining:
        return ["  estimate: nothing left to run"]
    left = {spec.name: [t for t in remaining if t.dataset.name == spec.name] for spec in grid.datasets}
    costs = {spec.name: cost_from_finished(finished, spec.name) or calibrate(spec, left[spec.name])
             for spec in grid.datasets if left[spec.name]}
    total, parts = 0.0, []
    for spec in grid.datasets:
        trials = left[spec.name]
        if not trials:
            continue
        cost = costs[spec.name] or borrowed_cost(grid, spec, costs)
        if cost is None:
            rate = fallback_rate(spec)
            if rate is None:
                return [f"  estimate: none ({spec.name} cannot be timed without a trained {grid.field.type} field)"]
            cost = TrialCost(0.0, 1.0 / rate, "a synthetic render now: no per-trial cost or empty space counted")
        seconds = float(sum(cost.seconds(t.frame_passes).sum() for t in trials))
        total += seconds
        parts.append(f"    {spec.name}: {len(trials):,} trials, {cost.intercept:.2f} s + {cost.slope * 1e6:.3f} s per "
                     f"million forward passes ({cost.source}) -> {seconds / 3600:.2f} h ({seconds:,.0f} s) of one worker")
    hours = total / slots / 3600
    unit = "trial" if grid.sequence is None else "frame of a tracked sequence"
    return [f"  estimate: {hours:.2f} h on {slots} worker{'s' * (slots > 1)} for the {len(remaining):,} trials "
            f"left (seconds per {unit} = a + b x forward passes, per dataset):", *parts]
