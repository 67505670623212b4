"""The Scheduler's logic with its Ray calls faked (no Ray started): retries, the failed-start
limit, scene affinity, replacement of a lost worker."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from ray.exceptions import RayError

from orchestrator.placement import MAX_FAILED_STARTS_PER_WORKER, Pending, Scheduler


class Ref:
    """A call in flight: its value, or the error ``get`` raises."""

    def __init__(self, value=None, error: Exception | None = None):
        self.value, self.error = value, error


class FakeRay:
    """RayCalls in memory: every call is ready at once; ``outcome(trial_id, attempt)`` says how a
    trial attempt ends ("ok", "failed" or "lost": its worker dies), ``starts_fail`` makes every
    worker fail to start."""

    def __init__(self, outcome=lambda trial_id, attempt: "ok", starts_fail: bool = False):
        self.outcome, self.starts_fail = outcome, starts_fail
        self.started, self.killed, self.calls, self.attempts = [], [], [], {}

    def resources(self):
        return {"CPU": 8.0}

    available = resources

    def start(self, runner, options, threads):
        worker = f"worker{len(self.started)}"
        self.started.append(worker)
        return worker, Ref(error=RayError("cannot place") if self.starts_fail else None)

    def call(self, worker, scene, trials):
        self.calls.append((worker, scene.key, [trial_id for trial_id, _ in trials]))
        ends = []
        for trial_id, _ in trials:
            self.attempts[trial_id] = self.attempts.get(trial_id, 0) + 1
            ends.append(self.outcome(trial_id, self.attempts[trial_id]))
        if "lost" in ends:
            return Ref(error=RayError("worker died"))
        return Ref([{"trial_id": trial_id, "status": end, "metrics": {}, "iterations": [],
                     "error_message": None if end == "ok" else "boom", "worker": worker}
                    for (trial_id, _), end in zip(trials, ends)])

    def wait(self, refs, timeout):
        return refs[:1]

    def get(self, ref):
        if ref.error:
            raise ref.error
        return ref.value

    def kill(self, worker):
        self.killed.append(worker)


def schedule(fake: FakeRay, trials: list[Pending], **options) -> dict[str, tuple[str, int]]:
    """Run ``trials``; {trial_id: (final status, attempts)}."""
    scenes = {key: SimpleNamespace(key=key) for key in {t.key for t in trials}}
    ended = {}
    scheduler = Scheduler(None, scenes, ray=fake, **{"workers": 1, "trials_per_call": 1, **options})
    scheduler.run(trials, lambda pending, outcome: ended.setdefault(pending.trial_id,
                                                                   (outcome["status"], pending.attempts)))
    return ended


def trials(key: str, n: int) -> list[Pending]:
    return [Pending(f"{key}{i}", key, {}) for i in range(n)]


def test_a_failed_attempt_is_retried_up_to_max_retries():
    flaky = FakeRay(lambda trial_id, attempt: "ok" if trial_id == "a0" or attempt >= 3 else "failed")
    assert schedule(flaky, trials("a", 2), max_retries=2) == {"a0": ("ok", 1), "a1": ("ok", 3)}
    assert schedule(FakeRay(flaky.outcome), trials("a", 2), max_retries=1) == {"a0": ("ok", 1), "a1": ("failed", 2)}


def test_workers_that_never_start_stop_the_run_after_the_limit():
    fake = FakeRay(starts_fail=True)
    with pytest.raises(RuntimeError, match="keep failing to start"):
        schedule(fake, trials("a", 8), workers=2)
    # the two workers, then a replacement for each of the failures allowed (the limit is per slot);
    # the next failure stops the run, and the replacement still starting is killed
    assert len(fake.started) == 2 + MAX_FAILED_STARTS_PER_WORKER * 2
    assert fake.killed == [fake.started[-1]] and not fake.calls


def test_a_worker_keeps_to_the_scene_it_has_loaded():
    fake = FakeRay()
    schedule(fake, trials("a", 3) + trials("b", 5), trials_per_call=2)
    assert [key for _, key, _ in fake.calls] == ["b", "b", "b", "a", "a"]  # the longest queue first, then stays
    assert sorted(t for *_, ids in fake.calls for t in ids) == sorted(t.trial_id for t in trials("a", 3) + trials("b", 5))


def test_a_lost_worker_is_replaced_and_its_trials_run_again():
    fake = FakeRay(lambda trial_id, attempt: "lost" if (trial_id, attempt) == ("a1", 1) else "ok")
    assert schedule(fake, trials("a", 3)) == {"a0": ("ok", 1), "a1": ("ok", 2), "a2": ("ok", 1)}
    assert fake.started == ["worker0", "worker1"] and fake.killed[0] == "worker0"
    assert [worker for worker, key, ids in fake.calls if ids == ["a1"]] == ["worker0", "worker1"]


def test_the_default_worker_count_is_at_most_one_per_cpu():
    from orchestrator.placement import default_workers

    assert default_workers({"num_cpus": 0.01, "num_gpus": 0}, {"CPU": 2.0}) == 2
    assert default_workers({"num_cpus": 0.5, "num_gpus": 0}, {"CPU": 16.0}) == 16
    assert default_workers({"num_cpus": 2, "num_gpus": 0}, {"CPU": 16.0}) == 8
    assert default_workers({"num_cpus": 1, "num_gpus": 0.25}, {"CPU": 2.0, "GPU": 1.0}) == 2


def test_each_kind_of_worker_warning_is_said_once():
    """Every worker process raises its own copy (the native kernel's fallback, say): the launch says it once."""
    class Warns(FakeRay):
        def call(self, worker, scene, trials):
            ref = super().call(worker, scene, trials)
            for outcome in ref.value:
                outcome["warnings"] = ["RuntimeWarning: native kernel grid_render: no C compiler; using the torch path",
                                       f"UserWarning: {scene.key}"]
            return ref

    said = []
    scenes = {key: SimpleNamespace(key=key) for key in "ab"}
    scheduler = Scheduler(None, scenes, ray=Warns(), workers=2, trials_per_call=1)
    scheduler.run(trials("a", 3) + trials("b", 3), lambda pending, outcome: None, on_warning=said.append)
    assert sorted(line.split(" (worker")[0] for line in said) == [
        "RuntimeWarning: native kernel grid_render: no C compiler; using the torch path", "UserWarning: a", "UserWarning: b"]
    assert all("said once" in line for line in said)


def test_a_worker_call_returns_the_warnings_it_raised_each_once():
    import warnings

    from orchestrator.placement import warning_lines

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(3):
            warnings.warn("fallback", RuntimeWarning)
        warnings.warn("other")
    assert warning_lines(caught) == ["RuntimeWarning: fallback", "UserWarning: other"]
