"""Placing trials on Ray: one actor per worker slot, each keeping its scenes loaded.

A thin layer over Ray actors (in the spirit of ``ray.util.ActorPool``): the driver keeps a queue
of trials per scene, sends each worker a call of up to ``trials_per_call`` trials of one scene
(preferring a scene the worker has already loaded), keeps two calls in flight per worker so it is
never idle waiting for the driver, and hands every finished trial to ``on_outcome`` at once.
A trial whose attempt fails (an error in the trial, or its worker dying with its node) is queued
again up to ``max_retries`` times, then reported failed; a dead worker is replaced by a new actor
that joins once Ray has placed it. The Python warnings a call raises come back with its outcomes
and are said once per launch for each kind (``Scheduler.run``'s ``on_warning``), not once per
worker process.
"""

from __future__ import annotations

import logging
import os
import time
import warnings
from collections import deque
from dataclasses import dataclass, field

import ray

from orchestrator.grid import STALL_SECONDS
from orchestrator.scene import Scene

IN_FLIGHT_PER_WORKER = 2
MAX_FAILED_STARTS_PER_WORKER = 3
logger = logging.getLogger(__name__)


@ray.remote
class TrialWorker:
    """A worker slot: scenes stay loaded across calls, keyed by field key."""

    def __init__(self, runner, threads: int):
        import torch

        torch.set_num_threads(max(1, threads))
        self.runner, self.scenes = runner, {}
        self.device = "cuda" if ray.get_gpu_ids() and torch.cuda.is_available() else "cpu"
        self.name = f"{ray.get_runtime_context().get_node_id()[:8]}/{os.getpid()}"

    def ready(self) -> str:
        return self.name

    def run(self, scene: Scene, trials: list[tuple[str, dict]]) -> list[dict]:
        """The trials' outcomes, each with this worker's name and the warnings the call raised."""
        with warnings.catch_warnings(record=True) as caught:  # the process's filters, recorded not printed
            try:
                if scene.key not in self.scenes:
                    self.scenes[scene.key] = self.runner.load(scene, self.device)
                outcomes = self.runner.run(self.scenes[scene.key], trials, self.device)
            except Exception as error:  # noqa: BLE001 - a scene that cannot load fails its trials, as values
                from orchestrator.runner import failure

                outcomes = [failure(trial_id, error) for trial_id, _ in trials]
        said = warning_lines(caught)
        return [{**o, "worker": self.name, "warnings": said} for o in outcomes]


def warning_lines(caught: list[warnings.WarningMessage]) -> list[str]:
    """``Category: message`` of each distinct warning in ``caught``, in order."""
    return list(dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in caught))


@dataclass
class Pending:
    """A trial waiting to run: its id, scene key, TrialConfig kwargs and attempts so far."""

    trial_id: str
    key: str
    params: dict
    attempts: int = 0


@dataclass
class Slot:
    actor: object
    loaded: set = field(default_factory=set)
    in_flight: int = 0


class RayCalls:
    """The Ray calls a ``Scheduler`` makes, one method each (tests pass fakes with the same methods).
    A worker is an actor; a call's ``get`` raises ``ray.exceptions.RayError`` when its worker died."""

    def resources(self) -> dict[str, float]:
        return ray.cluster_resources()

    def available(self) -> dict[str, float]:
        return ray.available_resources()

    def start(self, runner, options: dict, threads: int) -> tuple[object, object]:
        """A new worker and the ref of its ``ready()`` call (it resolves once Ray has placed it)."""
        actor = TrialWorker.options(**options).remote(runner, threads)
        return actor, actor.ready.remote()

    def call(self, worker, scene: Scene, trials: list[tuple[str, dict]]):
        """The ref of ``worker.run(scene, trials)``: a list of outcomes (orchestrator.runner)."""
        return worker.run.remote(scene, trials)

    def wait(self, refs: list, timeout: float) -> list:
        """Those of ``refs`` that are ready (at most one), after at most ``timeout`` seconds."""
        return ray.wait(refs, num_returns=1, timeout=timeout)[0]

    def get(self, ref):
        return ray.get(ref)

    def kill(self, worker) -> None:
        ray.kill(worker)


def worker_options(num_cpus: float, num_gpus: float, resources: dict[str, float]) -> dict:
    """Actor resources: the GPU fraction only where the cluster (its ``resources``) has GPUs."""
    has_gpus = resources.get("GPU", 0) > 0
    return {"num_cpus": num_cpus, "num_gpus": num_gpus if has_gpus else 0,
            "scheduling_strategy": "SPREAD", "max_restarts": 0, "max_task_retries": 0}


def largest_node() -> dict[str, float]:
    """The CPUs and GPUs of the cluster's biggest alive node: an actor or a task must fit on one node."""
    nodes = [node["Resources"] for node in ray.nodes() if node["Alive"]]
    return {kind: max((r.get(kind, 0.0) for r in nodes), default=0.0) for kind in ("CPU", "GPU")}


def unfit_resources(num_cpus: float, num_gpus: float, train_num_gpus: float) -> list[str]:
    """The grid's ``resources`` settings that no node of the cluster can give (Ray would wait for
    such a node for ever), one sentence each; empty when everything fits."""
    node = largest_node()
    asks = [("num_cpus", num_cpus, "CPU")]
    if ray.cluster_resources().get("GPU", 0) > 0:  # GPU settings apply only where the cluster has GPUs
        asks += [("num_gpus", num_gpus, "GPU"), ("train_num_gpus", train_num_gpus, "GPU")]
    return [f"resources.{name} is {value:g}, but the largest node of the cluster has {node[kind]:g} {kind}s"
            for name, value, kind in asks if value > node[kind] + 1e-9]


def default_workers(options: dict, total: dict[str, float]) -> int:
    """As many worker slots as the cluster's resources (``total``) fit, and at most one per CPU
    (``num_cpus: 0.01`` would otherwise start a hundred torch processes per core)."""
    cpus = total.get("CPU", 1)
    if options["num_gpus"] > 0:
        fit = int(total.get("GPU", 0) / options["num_gpus"] + 1e-9)
    else:
        fit = int(cpus / options["num_cpus"] + 1e-9)
    return max(1, min(fit, int(cpus)))


class Scheduler:
    """Runs trials on a pool of TrialWorker actors until every trial has an outcome; ``ray`` makes
    its Ray calls (``RayCalls``, or a fake in tests)."""

    def __init__(self, runner, scenes: dict[str, Scene], num_cpus: float = 1.0, num_gpus: float = 0.0,
                 workers: int | None = None, trials_per_call: int = 4, max_retries: int = 2,
                 stall_seconds: float = STALL_SECONDS, ray: RayCalls | None = None):
        self.runner, self.scenes, self.stall_seconds = runner, scenes, stall_seconds
        self.ray = ray or RayCalls()
        self.options = worker_options(num_cpus, num_gpus, self.ray.resources())
        self.n_workers = workers or default_workers(self.options, self.ray.resources())
        self.trials_per_call, self.max_retries = trials_per_call, max_retries
        self.queues: dict[str, deque[Pending]] = {}
        self.starting: dict = {}  # ready() ref -> actor not yet placed
        self.slots: list[Slot] = []
        self.calls: dict = {}  # run() ref -> (slot, list[Pending])
        self.failed_starts = 0
        self.warned: set[str] = set()  # the kinds of worker warnings said so far

    def start_worker(self) -> None:
        actor, ready = self.ray.start(self.runner, self.options, int(max(1, self.options["num_cpus"])))
        self.starting[ready] = actor

    def run(self, trials: list[Pending], on_outcome, on_tick=lambda: None,
            on_warning=lambda message: logger.warning(f"warning: {message}")) -> None:
        """Run ``trials``; ``on_outcome(pending, outcome)`` gets each final outcome as it arrives,
        ``on_tick()`` is called at least once a second, ``on_warning(message)`` every ``stall_seconds``
        in which no worker was placed and no call returned, and once for each kind of warning the
        workers raise."""
        for trial in trials:
            self.queues.setdefault(trial.key, deque()).append(trial)
        self.n_workers = min(self.n_workers, -(-len(trials) // self.trials_per_call))  # no idle workers
        for _ in range(self.n_workers):
            self.start_worker()
        progress = time.monotonic()
        try:
            while self.calls or any(self.queues.values()):
                self.dispatch()
                ready = self.ray.wait([*self.calls, *self.starting], timeout=1.0)
                for ref in ready:
                    self.settle(ref, on_outcome, on_warning)
                if ready:
                    progress = time.monotonic()
                elif time.monotonic() - progress >= self.stall_seconds:
                    on_warning(self.stall_message(time.monotonic() - progress))
                    progress = time.monotonic()
                on_tick()
        finally:
            for actor in [*self.starting.values(), *(s.actor for s in self.slots)]:
                self.ray.kill(actor)

    def stall_message(self, seconds: float) -> str:
        """Why nothing has happened for ``seconds``: the workers Ray has not placed, the calls running."""
        free = self.ray.available()
        queued = sum(len(q) for q in self.queues.values())
        lines = [f"no progress for {seconds:.0f} s: {len(self.slots)} of {self.n_workers} workers running, "
                 f"{len(self.calls)} calls of up to {self.trials_per_call} trials running, {queued} trials queued"]
        if self.starting:
            lines.append(f"{len(self.starting)} workers not started yet (Ray places each where "
                         f"{self.options['num_cpus']:g} CPUs and {self.options['num_gpus']:g} GPUs are free; free now: "
                         f"{free.get('CPU', 0):g} CPUs, {free.get('GPU', 0):g} GPUs): their processes are starting, "
                         "or other jobs hold the cluster's resources")
        if self.calls:
            lines.append(f"the running trials have taken longer than {seconds:.0f} s so far: slow settings, or a "
                         "hung worker (stop with Ctrl-C; a relaunch resumes)")
        return "\n  ".join(lines)

    def dispatch(self) -> None:
        for slot in self.slots:
            while slot.in_flight < IN_FLIGHT_PER_WORKER and (batch := self.take(slot)):
                key = batch[0].key
                ref = self.ray.call(slot.actor, self.scenes[key], [(t.trial_id, t.params) for t in batch])
                slot.loaded.add(key)
                slot.in_flight += 1
                self.calls[ref] = (slot, batch)

    def take(self, slot: Slot) -> list[Pending]:
        """Up to trials_per_call trials of one scene: a scene the worker has loaded if it can."""
        keys = [k for k, q in self.queues.items() if q]
        if not keys:
            return []
        key = next((k for k in keys if k in slot.loaded), None) or max(keys, key=lambda k: len(self.queues[k]))
        queue = self.queues[key]
        return [queue.popleft() for _ in range(min(self.trials_per_call, len(queue)))]

    def settle(self, ref, on_outcome, on_warning) -> None:
        if ref in self.starting:
            actor = self.starting.pop(ref)
            try:
                self.ray.get(ref)
                self.slots.append(Slot(actor))
            except ray.exceptions.RayError as error:
                self.failed_starts += 1
                if self.failed_starts > MAX_FAILED_STARTS_PER_WORKER * self.n_workers:
                    raise RuntimeError(f"trial workers keep failing to start: {error}") from error
                self.replace_worker()
            return
        slot, batch = self.calls.pop(ref)
        slot.in_flight -= 1
        try:
            outcomes = self.ray.get(ref)
        except ray.exceptions.RayError as error:  # the worker (or its node) died: every trial failed
            self.drop(slot)
            outcomes = [{"trial_id": t.trial_id, "status": "failed", "metrics": {}, "iterations": [],
                         "error_message": f"worker lost: {type(error).__name__}: {str(error)[:500]}",
                         "worker": None} for t in batch]
        by_id = {t.trial_id: t for t in batch}
        for outcome in outcomes:
            for line in outcome.pop("warnings", ()):
                if line not in self.warned:
                    self.warned.add(line)
                    on_warning(f"{line} (worker {outcome['worker']}; said once, other workers may raise it too)")
            trial = by_id[outcome["trial_id"]]
            trial.attempts += 1
            if outcome["status"] == "ok" or trial.attempts > self.max_retries:
                on_outcome(trial, outcome)
            else:
                self.queues[trial.key].appendleft(trial)

    def drop(self, slot: Slot) -> None:
        if slot in self.slots:
            self.slots.remove(slot)
            self.ray.kill(slot.actor)
            self.replace_worker()

    def replace_worker(self) -> None:
        """Start a replacement; it joins when Ray places it (maybe never, if its node is gone)."""
        if len(self.slots) + len(self.starting) < self.n_workers:
            self.start_worker()
