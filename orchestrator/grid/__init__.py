"""Grid YAML files: a pydantic schema checked on load, expansion into trials, stable trial ids.

A grid names its axes (datasets, samplers, modes, n_poses, n_pixels, n_pts, seeds) and the
settings shared by every trial (iterations, sigma_e, further trial settings, the field, the
resources per trial, where results go, MLflow). Every combination of the axes is one trial.
A grid with a ``sequence`` mapping is a *tracking grid*: each trial tracks one sequence of frames
(:mod:`nerfloc_core.track`), every frame a trial of the axes' budget, later frames started from
the motion model; its ``length``, ``motion_rotation_deg`` and ``motion_translation`` are axes too.

- :mod:`~orchestrator.grid.schema`: the pydantic models and the axes' values per dataset;
- :mod:`~orchestrator.grid.loading`: ``load_grid`` (YAML, overrides, checks; GridError);
- :mod:`~orchestrator.grid.trials`: ``TrialSpec`` and ``expand``;
- :mod:`~orchestrator.grid.identity`: field keys and the stated settings trial ids hash.
"""

from orchestrator.grid.identity import (SAMPLER_SETTING_NAMES, canonical_hash, field_key, train_settings,
                                        with_resampler_settings, with_sampler_settings)
from orchestrator.grid.loading import GridError, load_grid, parse_yaml
from orchestrator.grid.schema import (AXES, REPLICATE_STRIDE, SEQUENCE_AXES, STALL_SECONDS, DatasetSpec, FieldSpec,
                                      Grid, SequenceSpec)
from orchestrator.grid.trials import InvalidTrial, TrialSpec, expand

__all__ = ["AXES", "REPLICATE_STRIDE", "SAMPLER_SETTING_NAMES", "SEQUENCE_AXES", "STALL_SECONDS", "DatasetSpec",
           "FieldSpec", "Grid", "GridError", "InvalidTrial", "SequenceSpec", "TrialSpec", "canonical_hash", "expand",
           "field_key", "load_grid", "parse_yaml", "train_settings", "with_resampler_settings", "with_sampler_settings"]
