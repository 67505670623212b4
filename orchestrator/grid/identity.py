"""The identities a launch keeps across launches: field keys and the stated settings a trial id hashes.

A trial's id is a hash of its full configuration as the grid states it (every axis value and
shared setting, plus the field's identity), so the same trial in a later launch has the same id.
Sampler settings (``orb_detector``) are the exception: a trial states those its sampler takes,
at the sampler's default where the grid is silent, and drops the others. So ORB trials name
the detector they ran, and setting it renames no rand trial. Resamplers likewise: a trial states
the settings of its resampler only (``mcl_*`` for "mcl"), and the paper's resampler is never
stated, so grids written before the axis keep their trial ids.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from nerfloc_core.localise.resamplers import PAPER_RESAMPLER, RESAMPLERS as RESAMPLER_REGISTRY
from nerfloc_core.localise.samplers import sampler_settings
from orchestrator.grid.schema import SAMPLERS, DatasetSpec, Grid


def canonical_hash(value: Any, length: int = 16) -> str:
    """A hex digest of a plain-data value, independent of key order."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:length]


def train_settings(grid: Grid, dataset: DatasetSpec) -> dict[str, Any]:
    """The TrainConfig settings of a dataset's grid field: ``field.train``, then the dataset's own ``train``."""
    return {**grid.field.train, **dataset.train}


def field_key(grid: Grid, dataset: DatasetSpec) -> str:
    """The identity of the field a dataset's trials run in: the dataset and the field settings (the
    type as recorded: ``procedural`` and ``exact`` give one key)."""
    described = dataset.model_dump(exclude={"train", "trial", "image_size", "resamplers", "sequence"})  # the same keys as before datasets had settings
    field = grid.field.model_dump() | {"type": grid.field.recorded_type, "train": train_settings(grid, dataset)}
    return canonical_hash({"dataset": described, "field": field})


SAMPLER_SETTING_NAMES = sorted({name for sampler in SAMPLERS for name in sampler_settings(sampler)})


def with_sampler_settings(params: dict) -> dict:
    """``params`` stating every setting its sampler takes (the sampler's default where unset) and
    none that it ignores: ``orb_detector`` belongs to ORB trials only."""
    takes = sampler_settings(params["sampler"])
    kept = {k: v for k, v in params.items() if k not in SAMPLER_SETTING_NAMES or k in takes}
    return {**takes, **kept}


RESAMPLER_SETTING_NAMES = sorted({name for r in RESAMPLER_REGISTRY.values() for name in r.settings})


def with_resampler_settings(params: dict) -> dict:
    """``params`` stating every setting its resampler takes (the resampler's default where unset)
    and no other resampler's; the paper's resampler is left unstated."""
    name = params.get("resampler", PAPER_RESAMPLER)
    takes = RESAMPLER_REGISTRY[name].settings
    kept = {k: v for k, v in params.items() if k not in RESAMPLER_SETTING_NAMES or k in takes}
    if name == PAPER_RESAMPLER:
        kept.pop("resampler", None)
    return {**takes, **kept}
