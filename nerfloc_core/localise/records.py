"""What a trial asks of the renderer and what it reports: :class:`RenderRequest`, :class:`Trace`,
:class:`IterationRecord` and :class:`TrialResult`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field as dataclass_field

import numpy as np
import torch

from nerfloc_core.localise.config import TrialConfig


@dataclass
class IterationRecord:
    iteration: int  # 1-based
    error_pct: float
    translation_error_pct: float
    rotation_error_pct: float
    rotation_error_deg: float
    best_weight: float
    cumulative_forward_passes: int
    cumulative_points_evaluated: int  # of those, the points the field computed (empty space skipped)


@dataclass
class TrialResult:
    config: TrialConfig
    query_view: int
    error_pct: float
    translation_error_pct: float
    rotation_error_pct: float
    rotation_error_deg: float
    forward_passes: int
    points_evaluated: int  # field evaluations actually made (forward_passes less the empty space skipped)
    forward_passes_to_10pct: int | None
    n_pixels_rendered: int  # pixels rendered per pose per iteration (patch: centres * 9)
    iterations: list[IterationRecord]
    top_poses: list  # (n_top, 4, 4) nested lists, highest weight first
    top_weights: list[float]
    pixels: list  # (k, 2) [row, col] rendered at the last iteration
    wall_seconds: float
    final_poses: list = dataclass_field(default_factory=list)  # (n_poses, 4, 4) the last iteration's particles

    def to_dict(self) -> dict:
        return asdict(self) | {"config": self.config.model_dump()}


@dataclass(frozen=True)
class RenderRequest:
    """Render ``pixels`` (K, 2) long (row, col) from every pose (P, 4, 4) with ``n_pts`` samples per ray."""

    poses: torch.Tensor
    pixels: torch.Tensor
    n_pts: int


@dataclass
class Trace:
    """What Algorithm 1 returns: the per-iteration records and the last iteration's top particles."""

    iterations: list[IterationRecord] = dataclass_field(default_factory=list)
    top_poses: np.ndarray | None = None  # (n_top, 4, 4)
    top_weights: np.ndarray | None = None  # (n_top,)
    pixels: np.ndarray | None = None  # (k, 2)
    final_poses: np.ndarray | None = None  # (n_poses, 4, 4): every particle of the last iteration
