"""The fields stage's progress: what a training task sends (throttled) and what the driver shows."""

from __future__ import annotations

from dataclasses import asdict

import pytest

from nerfloc_core.train import TrainProgress
from orchestrator.fields_cache import FieldsProgress, describe, reporter, throttled


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def progress(step: int, fraction: float, seconds: float, test_psnr=None) -> TrainProgress:
    return TrainProgress(step=step, fraction=fraction, wall_seconds=seconds, batch_psnr=21.5, test_psnr=test_psnr)


def test_a_task_reports_at_most_every_few_seconds_and_always_its_last_step():
    clock, sent = Clock(), []
    report = throttled(sent.append, seconds=2.0, clock=clock)
    for step in range(1, 11):  # a step every 0.5 s
        clock.now = 0.5 * step
        report(progress(step, step / 10, clock.now))
    assert [p.step for p in sent] == [1, 5, 9, 10]


def test_a_task_puts_its_reports_on_the_queue_even_while_the_queue_is_empty():
    class Queue(list):  # like ray.util.queue.Queue: len() is its size, so an empty one is falsy
        def put_nowait(self, item):
            self.append(item)

    queue = Queue()
    report = reporter(queue, "lego")
    report(progress(1, 0.1, 1.0))
    assert queue == [("lego", asdict(progress(1, 0.1, 1.0)))]
    assert reporter(None, "lego") is None


def test_the_time_left_scales_the_time_so_far_by_what_is_still_to_do():
    assert describe(asdict(progress(300, 0.25, 240.0, 24.1))) == \
        "step 300, test PSNR 24.10 dB, batch PSNR 21.50 dB, about 12 min left"
    assert describe(asdict(progress(30, 0.5, 40.0))) == "step 30, batch PSNR 21.50 dB, about 40 s left"
    assert describe(asdict(progress(0, 0.0, 0.0))).endswith("starting")
    assert describe(asdict(progress(60, 1.0, 80.0))).endswith("evaluating")


def test_without_bars_one_line_for_every_field_every_30_s_and_one_when_each_is_trained():
    clock, lines = Clock(), []
    board = FieldsProgress(["lego", "fern"], bar=False, clock=clock, write=lines.append)
    board.update("lego", asdict(progress(100, 0.1, 20.0)))
    clock.now = 29.0
    board.tick()
    assert lines == []
    board.update("fern", asdict(progress(50, 0.2, 20.0, 19.0)))
    clock.now = 31.0
    board.tick()
    clock.now = 40.0
    board.tick()
    assert lines == ["fields stage: lego 10% (step 100, batch PSNR 21.50 dB, about 3 min left); "
                     "fern 20% (step 50, test PSNR 19.00 dB, batch PSNR 21.50 dB, about 80 s left)"]
    board.finished("lego", {"steps": 1000, "train_wall_seconds": 200.4, "test_psnr": {"n_pts_64": 27.912}})
    assert lines[-1] == "fields stage: lego trained: 1000 steps in 200 s, test PSNR (dB) n_pts_64 27.91"
    clock.now = 75.0
    board.tick()
    assert lines[-1].startswith("fields stage: fern 20%") and "lego" not in lines[-1]
    board.close()


def test_with_bars_each_field_has_its_own_showing_its_last_report(capsys):
    board = FieldsProgress(["lego", "fern"], bar=True)
    board.update("fern", asdict(progress(50, 0.4, 30.0, 19.0)))
    assert board.bars["fern"].n == 40.0 and "test PSNR 19.00 dB" in board.bars["fern"].postfix
    assert board.bars["lego"].n == 0
    board.close()


@pytest.mark.parametrize("bar", [False, True])
def test_a_dataset_rendering_into_the_cache_gets_a_line_every_30_s_and_one_when_done(bar):
    """The procedural render into the cache once ran for minutes without a word."""
    clock, lines = Clock(), []
    board = FieldsProgress([], bar=bar, clock=clock, write=lines.append, rendering=["procedural"])
    for now in (10.0, 29.0):
        clock.now = now
        board.tick()
    assert lines == []
    clock.now = 31.0
    board.tick()
    clock.now = 125.0
    board.tick()
    assert lines == ["fields stage: rendering procedural into the cache, 31 s so far",
                     "fields stage: rendering procedural into the cache, 2.1 min so far"]
    board.rendered("procedural")
    assert lines[-1] == "fields stage: procedural rendered into the cache in 2.1 min"
    clock.now = 200.0
    board.tick()
    assert len(lines) == 3
    board.close()


def test_the_final_evaluation_reports_each_view_and_keeps_to_its_share_of_the_training_time():
    """A 2-minute training run once evaluated silently for 7.5 minutes."""
    from nerfloc_core.train import TrainConfig, evaluated_views

    now = [0.0]

    def evaluate(view):
        now[0] += 10.0  # 10 s a view
        return {"n_pts_16": float(view)}

    reports = []
    config = TrainConfig(steps=10, eval_fraction=0.25)
    views = evaluated_views(25, config, 120.0, evaluate, reports.append, None, clock=lambda: now[0])
    assert len(views) == 3 and now[0] == 30.0  # 25 % of 120 s: three views of 10 s
    now[0] = 0.0
    assert len(evaluated_views(25, TrainConfig(steps=10, eval_fraction=0), 120.0, evaluate, clock=lambda: now[0])) == 25
    assert len(evaluated_views(25, config, 1.0, evaluate, clock=lambda: now[0])) == 1  # at least one
    assert "evaluating test view 3 of 25" in describe({"step": 10, "fraction": 1.0, "wall_seconds": 120.0,
                                                        "batch_psnr": float("nan"), "test_psnr": 20.0,
                                                        "evaluated": "test view 3 of 25"})
