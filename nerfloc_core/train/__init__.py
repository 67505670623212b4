"""Train a :class:`~nerfloc_core.fields.grid.GridField` on a dataset's train split.

The settings are :mod:`.config`'s :class:`TrainConfig`; the training loop, its checkpoints and its
evaluation are :mod:`.training`. ``python -m nerfloc_core.train`` trains from the command line
(:mod:`nerfloc_core.cli.train`).
"""

from nerfloc_core.train.config import FINAL_EVALUATION_ONLY, TrainConfig, training_settings
from nerfloc_core.train.training import (STATE_FILE, TrainProgress, TrainState, TrainSummary, evaluated_views,
                                         stage_resolution, train_field)

__all__ = ["FINAL_EVALUATION_ONLY", "STATE_FILE", "TrainConfig", "TrainProgress", "TrainState", "TrainSummary",
           "evaluated_views", "stage_resolution", "train_field", "training_settings"]
