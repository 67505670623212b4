"""What a worker loads once and runs trials in: a dataset of a grid and the field it is localised in."""

from __future__ import annotations

from dataclasses import dataclass

from orchestrator.grid import DatasetSpec


@dataclass(frozen=True)
class Scene:
    """A worker's scene, plain data (it crosses Ray). ``checkpoint``: the path or URI of the
    field's saved checkpoint (``nerfloc_core.fields.io``), or None for the procedural scene's own
    field (a grid's ``field: procedural``); ``train``: the TrainConfig settings the fields stage trains
    that checkpoint with where it is missing, or None for a given one."""

    key: str  # the field key (orchestrator.grid.field_key)
    dataset: DatasetSpec
    data_root: str
    checkpoint: str | None
    train: dict | None = None
    dataset_cache: str | None = None  # path or URI of a procedural scene's rendering, else None

    @property
    def name(self) -> str:
        """The grid's name of the dataset."""
        return self.dataset.name
