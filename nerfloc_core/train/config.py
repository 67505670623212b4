"""Training's settings: :class:`TrainConfig`, and which of them a resumed run may change."""

from __future__ import annotations

import time
from typing import Literal

from pydantic import BaseModel, ConfigDict, model_validator

CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


class TrainConfig(BaseModel):
    """Every knob of a training run, checked when made. Set ``steps`` > 0 for a fixed number of steps, else ``minutes``."""

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)  # docstrings: the --help texts

    steps: int = 0
    """training steps; 0: train for minutes instead"""
    minutes: float = 10.0
    """training time when steps is 0"""
    clock: Literal[tuple(CLOCKS)] = "wall"
    """what minutes counts: 'wall' seconds, or this process's 'cpu' seconds"""
    seed: int = 0
    """seed of the initial field and the ray batches"""
    batch_rays: int = 8192
    """rays per training step"""
    resolutions: tuple[int, ...] = (64, 96, 128, 160)
    """grid vertices along the box's longest side, per stage"""
    stage_starts: tuple[float, ...] = (0.0, 0.1, 0.25, 0.45)
    """progress (0..1) at which each stage begins; the first is 0"""
    n_features: int = 12
    """features per grid vertex"""
    hidden: int = 32
    """colour MLP width: 32 trains further in 10 minutes than 64 (BENCHMARKS.md, "Training")"""
    object_bound: float = 1.5
    """initial box of object scenes: [-b, b]^3 (NDC scenes: around the train rays)"""
    shrink_margin: float = 0.05
    """margin added around the occupied box, as a fraction of its size"""
    occupied_alpha: float = 1e-3
    """a voxel is occupied when its density gives this alpha over one voxel"""
    carve_background: bool = True
    """white-background scenes: start empty wherever a train view sees background"""
    step_voxels: float = 0.5
    """spacing of the training samples along a ray, in voxels"""
    weight_threshold: float = 1e-4
    """samples with less weight than this are skipped"""
    lr_grid: float = 0.1
    """learning rate of the grid's features"""
    lr_mlp: float = 1e-3
    """learning rate of the colour MLP"""
    lr_final_factor: float = 0.1
    """learning rates decay exponentially to this factor at the end"""
    eval_every_s: float = 60.0
    """PSNR-vs-time curve: evaluate every this many training seconds"""
    curve_views: int = 5
    """PSNR-vs-time curve: on this many test views (the final evaluation uses all)"""
    eval_pts: tuple[int, ...] = (16, 32, 64)
    """renderer N_pts to report test PSNR at"""
    test_views: int = 0
    """final evaluation on the first this many test views (0: all)"""
    eval_fraction: float = 0.25
    """the final evaluation renders one test view at a time and stops before a view that, at the mean time of
    the views so far, would take it past this fraction of the training wall time; at least one view; 0: no limit"""
    checkpoint_every_s: float = 60.0
    """seconds between checkpoints (a stopped run resumes from the last)"""

    @model_validator(mode="after")
    def _consistent(self):
        if len(self.resolutions) != len(self.stage_starts) or self.stage_starts[:1] != (0.0,):
            raise ValueError("resolutions and stage_starts need the same length, and stage_starts[0] must be 0")
        if self.steps <= 0 and self.minutes <= 0:
            raise ValueError("set steps > 0 or minutes > 0")
        return self


FINAL_EVALUATION_ONLY = ("eval_fraction",)  # settings a run resumes across: they change no training step


def training_settings(settings: dict) -> dict:
    """A TrainConfig's settings (as a dict) less the final evaluation's own (``FINAL_EVALUATION_ONLY``)."""
    return {k: v for k, v in settings.items() if k not in FINAL_EVALUATION_ONLY}
