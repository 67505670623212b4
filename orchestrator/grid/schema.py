"""The grid YAML's schema: pydantic models checked on load (every fault names its key).

A grid names its axes (datasets, samplers, modes, n_poses, n_pixels, n_pts, seeds; optionally
replicates, resamplers, iterations and a tracking grid's sequence axes) and the settings shared by
every trial. The axis functions here say which values each axis takes for a dataset.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (AfterValidator, BaseModel, ConfigDict, Field, create_model, field_validator, model_serializer,
                      model_validator)

from nerfloc_core.datasets import FORMATS, scene_folder
from nerfloc_core.localise import MODES, TrialConfig
from nerfloc_core.localise.resamplers import RESAMPLERS as RESAMPLER_REGISTRY
from nerfloc_core.localise.samplers import SAMPLERS as SAMPLER_REGISTRY
from nerfloc_core.train import TrainConfig

SAMPLERS = tuple(SAMPLER_REGISTRY)
RESAMPLERS = tuple(RESAMPLER_REGISTRY)
# Each axis of a grid and the TrialConfig setting it gives every trial, in the order trial params state them.
AXIS_SETTINGS = {"samplers": "sampler", "modes": "mode", "n_poses": "n_poses", "n_pixels": "n_pixels",
                 "n_pts": "n_pts", "seeds": "seed"}
AXES = tuple(AXIS_SETTINGS)
# TrialConfig keys that come from the grid's own axes and settings (never from `trial:`).
TRIAL_KEYS_FROM_GRID = ("dataset", *AXIS_SETTINGS.values(), "replicate", "iterations", "sigma_e")

PositiveInt = Annotated[int, Field(gt=0)]
STALL_SECONDS = 600.0  # a launch in which no worker was placed and no call returned for this long says why
MAX_TRIALS = 200_000  # trials of one grid, counted before any is made (the paper's full grid has 17,820)
MAX_NAME = 100  # characters of a grid's or a dataset's name: it becomes folder names (<dataset>-<field key>/)
MAX_SEED = 2**32  # seeds are below it (numpy's SeedSequence takes any; a Parquet int64 column does not)
SEQUENCE_KINDS = ("path", "views")  # nerfloc_core.track's path_sequence and view_sequence
SEQUENCE_AXES = ("length", "motion_rotation_deg", "motion_translation")
REPLICATE_STRIDE = 10_000  # a tracking replicate's frames are replicates r * stride + k (so at most this many frames)


def not_only_dots(name: str) -> str:
    """A name that becomes a folder (results/<grid name>, <dataset folder>/<name>) must not be . or .."""
    if set(name) == {"."}:
        raise ValueError(f"{name!r} names no folder of its own: use letters or digits")
    return name


def trial_keys_are_not_axes(values: dict) -> dict:
    """A ``trial:`` mapping may not set what the grid's own axes and settings set."""
    clash = sorted(set(values) & set(TRIAL_KEYS_FROM_GRID))
    if clash:
        raise ValueError(f"{clash} are set by the grid's own keys, not under 'trial'")
    return values


def some_settings(model: type[BaseModel]):
    """The type of a mapping of some of ``model``'s settings: each key one of its fields, each value
    checked by that field (checks across settings come when the model is made). The mapping keeps
    its values as written: trial ids and field keys hash them."""
    fields = {name: (Annotated[(f.annotation, *f.metadata)] if f.metadata else f.annotation, None)
              for name, f in model.model_fields.items()}
    some = create_model(f"Some{model.__name__}", __config__=ConfigDict(extra="forbid"), **fields)

    def checked(values: dict) -> dict:
        some.model_validate(values)
        return values

    return Annotated[dict[str, Any], AfterValidator(checked)]


TrainSettings = some_settings(TrainConfig)
# A grid's (or a dataset's) ``trial:`` mapping: TrialConfig settings other than those the grid's own keys set.
TrialSettings = Annotated[some_settings(TrialConfig), AfterValidator(trial_keys_are_not_axes)]

class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class WithoutUnsetSequence(Strict):
    """A model whose plain data leaves out ``sequence`` where it is None: the grids and datasets
    that track nothing dump (into ``grid.yaml``, into field keys) as before tracking grids."""

    @model_serializer(mode="wrap")
    def _drop_unset_sequence(self, handler):
        data = handler(self)
        if isinstance(data, dict) and data.get("sequence", 0) is None:
            del data["sequence"]
        return data


NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class SequenceSpec(Strict):
    """What a tracking grid's trials track (:mod:`nerfloc_core.track`): a ``path`` rendered from the
    field from a test view, or a dataset's ``views`` of ``split`` in name order; ``length`` frames
    (an axis); later frames start from the motion model with noise ``motion_rotation_deg`` and
    ``motion_translation`` (axes; :class:`~nerfloc_core.track.MotionModel`); the first frame runs
    ``first_iterations`` (default: the grid's iterations)."""

    kind: Literal[SEQUENCE_KINDS] = "path"
    length: Annotated[list[Annotated[int, Field(ge=2, le=REPLICATE_STRIDE)]], Field(min_length=1)] = [8]
    motion_rotation_deg: Annotated[list[NonNegative], Field(min_length=1)] = [2.0]
    motion_translation: Annotated[list[NonNegative], Field(min_length=1)] = [0.05]
    constant_velocity: bool = True
    first_iterations: PositiveInt | None = None
    start_view: Annotated[int, Field(ge=0)] = 0  # path: its first test view; views: the first view
    split: str = "test"  # views: the split, or "all" (every split's views, in name order)
    path_rotation_deg: Annotated[float, Field(allow_inf_nan=False)] = 2.0  # path: degrees per frame
    path_translation: Annotated[float, Field(allow_inf_nan=False)] = 0.02  # path, forward-facing: shift per frame

    @field_validator(*SEQUENCE_AXES)
    @classmethod
    def _no_repeats(cls, values):
        repeated = sorted({str(v) for v in values if values.count(v) > 1})
        if repeated:
            raise ValueError(f"repeated values {repeated}")
        return values


SequenceSettings = some_settings(SequenceSpec)  # a dataset's own sequence settings, over the grid's


class DatasetSpec(WithoutUnsetSequence):
    """One scene: its name, format, and folder relative to the data root (default per format)."""

    name: Annotated[str, Field(min_length=1, max_length=MAX_NAME, pattern=r"^[A-Za-z0-9_.-]+$")]
    format: Literal[FORMATS]
    path: str | None = None
    resamplers: Annotated[list[Literal[RESAMPLERS]], Field(min_length=1)] | None = None  # over the grid's
    options: dict[str, Any] = {}  # passed to the format's loader (downscale, factor, resolution...)
    train: TrainSettings = {}  # TrainConfig settings for this dataset's grid field, over field.train
    trial: TrialSettings = {}  # TrialConfig settings for this dataset's trials, over the grid's trial
    image_size: tuple[PositiveInt, PositiveInt] | None = None  # (width, height) the loaded images must have
    sequence: SequenceSettings | None = None  # a tracking grid's sequence settings for this dataset, over the grid's

    _name = field_validator("name")(not_only_dots)

    @model_validator(mode="after")
    def _path_is_relative(self):
        if self.path is not None and (Path(self.path).is_absolute() or ".." in Path(self.path).parts):
            raise ValueError(f"path {self.path!r} must be relative to the data root, inside it")
        return self

    @property
    def folder(self) -> str | None:
        """The scene folder relative to the data root; None for the built-in procedural scenes."""
        if self.format == "procedural":
            return None
        return scene_folder(self.name, self.format, self.path)

    @property
    def forward_facing(self) -> bool:
        """Whether the scene is forward-facing (LLFF, the forward procedural scene), as its loader says."""
        return self.format == "llff" or (self.format == "procedural" and self.name.endswith("_forward"))


class FieldSpec(Strict):
    """Which radiance field each dataset is localised in, by its type.

    ``procedural``: the procedural scene's own analytic field (no training; ``exact``, its former
    name, is read too). ``grid``: a field trained by ``nerfloc_core.train.train_field`` with the
    ``train`` settings (a launch stage, cached). ``checkpoint`` names where the field comes from,
    not its kind: a saved field, ``checkpoint`` is a path template with ``{dataset}``.
    """

    type: Annotated[Literal["grid", "procedural", "checkpoint", "exact"], Field(
        description="procedural: the procedural scene's own field (exact: its former name); grid: trained "
                    "with the train settings; checkpoint: a saved field of any kind, named by where it comes "
                    "from (the checkpoint path)")] = "grid"
    train: TrainSettings = {}
    checkpoint: str | None = None

    @model_validator(mode="after")
    def _consistent(self):
        if self.type == "checkpoint" and not self.checkpoint:
            raise ValueError("field type 'checkpoint' needs a 'checkpoint' path template")
        if self.type != "checkpoint" and self.checkpoint:
            raise ValueError(f"'checkpoint' is only used with field type 'checkpoint', not {self.type!r}")
        if self.type != "grid" and self.train:
            raise ValueError(f"'train' settings are only used with field type 'grid', not {self.type!r}")
        return self

    @property
    def procedural(self) -> bool:
        """Whether this is the procedural scene's own field (stated ``procedural`` or ``exact``)."""
        return self.type in ("procedural", "exact")

    @property
    def recorded_type(self) -> str:
        """The type as field keys hash it and results rows record it: the procedural field keeps its
        former name ``exact`` there, so either spelling gives the same field keys and trial ids."""
        return "exact" if self.procedural else self.type


class Resources(Strict):
    """What each worker slot asks Ray for, and how trials are scheduled on it."""

    num_cpus: Annotated[float, Field(gt=0)] = 1.0
    num_gpus: Annotated[float, Field(ge=0, le=1)] = 0.25  # used only where the cluster has GPUs
    workers: PositiveInt | None = None  # worker slots; default: as many as the cluster fits
    # trials of one dataset rendered together (run_trials_batched): on CPU 1.1-2.8x faster than one
    # by one, same outcomes (BENCHMARKS.md, "Batching trials of one scene"); at most trials_per_call
    batch_trials: PositiveInt = 4
    trials_per_call: PositiveInt = 4  # trials sent to a worker in one call (scheduling overhead)
    max_retries: Annotated[int, Field(ge=0)] = 2  # extra attempts of a failed trial
    train_num_gpus: Annotated[float, Field(ge=0)] = 1.0  # for the training stage, where GPUs exist
    stall_seconds: Annotated[float, Field(gt=0)] = STALL_SECONDS


class ResultsSpec(Strict):
    """Where results and trained fields go: a local path or a URI pyarrow understands."""

    dir: str | None = None  # default: results/<grid name>
    models: str = "models"  # trained-field cache


class MlflowSpec(Strict):
    enabled: bool = True
    tracking_uri: str | None = None  # default: $MLFLOW_TRACKING_URI, else sqlite in the results dir
    experiment: str | None = None  # default: the grid name


TRIAL_ITERATIONS = TrialConfig.model_fields["iterations"].default


class Grid(WithoutUnsetSequence):
    """A whole grid file."""

    name: Annotated[str, Field(min_length=1, max_length=MAX_NAME, pattern=r"^[A-Za-z0-9_.-]+$")]
    description: str = ""
    data_root: str | None = None
    datasets: Annotated[list[DatasetSpec], Field(min_length=1)]
    samplers: Annotated[list[Literal[SAMPLERS]], Field(min_length=1)]
    modes: Annotated[list[Literal[MODES]], Field(min_length=1)]
    n_poses: Annotated[list[PositiveInt], Field(min_length=1)]
    n_pixels: Annotated[list[PositiveInt], Field(min_length=1)]
    n_pts: Annotated[list[PositiveInt], Field(min_length=1)]
    seeds: Annotated[list[Annotated[int, Field(ge=0, lt=MAX_SEED)]], Field(min_length=1)]
    resamplers: Annotated[list[Literal[RESAMPLERS]], Field(min_length=1)] | None = None  # default: the paper's
    # independent starts per seed: replicate r runs test view r mod n_views from its own start
    # (TrialConfig.replicate); unset, a seed is one start on one view, as in grids written before
    replicates: PositiveInt | None = None
    iterations: int | Annotated[list[int], Field(min_length=1)] = TRIAL_ITERATIONS  # a list: an axis
    sigma_e: float = TrialConfig.model_fields["sigma_e"]
    trial: TrialSettings = {}  # further TrialConfig settings shared by every trial
    field: FieldSpec = FieldSpec()
    resources: Resources = Resources()
    results: ResultsSpec = ResultsSpec()
    mlflow: MlflowSpec = MlflowSpec()
    sequence: SequenceSpec | None = None  # set: a tracking grid (the module)

    @field_validator("datasets", "resamplers", "iterations", *AXES)
    @classmethod
    def _no_repeats(cls, values):
        if values is None or isinstance(values, int):
            return values
        keys = [v.name if isinstance(v, DatasetSpec) else v for v in values]
        repeated = sorted({str(k) for k in keys if keys.count(k) > 1})
        if repeated:
            raise ValueError(f"repeated values {repeated}")
        return values

    _name = field_validator("name")(not_only_dots)

    @field_validator("iterations")
    @classmethod
    def _positive_iterations(cls, value):
        low = [v for v in ([value] if isinstance(value, int) else value) if v < 1]
        if low:
            raise ValueError(f"iterations must be at least 1, got {low[0]}")
        return value

    @model_validator(mode="after")
    def _procedural_field_needs_procedural_scenes(self):
        if self.field.procedural:
            real = [d.name for d in self.datasets if d.format != "procedural"]
            if real:
                raise ValueError(f"field type {self.field.type!r} exists only for procedural scenes, not {real}")
        return self

    @model_validator(mode="after")
    def _resamplers_fit_their_scenes(self):
        for dataset in self.datasets:
            stated = set(dataset_resamplers(self, dataset)) - {None}
            if stated and "resampler" in {**self.trial, **dataset.trial}:
                raise ValueError(f"dataset {dataset.name!r}: the resampler is set by 'resamplers', not under 'trial'")
            kind = "forward" if dataset.forward_facing else "object"
            wrong = sorted(name for name in stated if kind not in RESAMPLER_REGISTRY[name].kinds)
            if wrong:
                raise ValueError(f"dataset {dataset.name!r} is forward-facing: resamplers {wrong} work on object "
                                 "scenes only (give it 'resamplers' of its own)")
        return self

    @model_validator(mode="after")
    def _sequences_fit_the_grid(self):
        own = [d.name for d in self.datasets if d.sequence is not None]
        if own and self.sequence is None:
            raise ValueError(f"datasets {own} have 'sequence' settings, but the grid has no 'sequence': "
                             "only a tracking grid tracks sequences")
        for dataset in self.datasets if self.sequence is not None else []:
            spec = dataset_sequence(self, dataset)
            if dataset.format == "procedural" and spec.kind == "views":
                raise ValueError(f"dataset {dataset.name!r}: sequence kind 'views' needs a dataset with photos; "
                                 "the procedural scenes track a 'path'")
        return self

    @model_validator(mode="after")
    def _not_too_many_trials(self):
        count = trial_count(self)
        if count > MAX_TRIALS:
            axes = [f"{len(getattr(self, a))} {a}" for a in AXES] + [f"{self.replicates or 1} replicates"]
            axes += [] if isinstance(self.iterations, int) else [f"{len(self.iterations)} iterations"]
            per = "dataset and resampler" + ("" if self.sequence is None else " and sequence")
            raise ValueError(f"the axes make {count:,} trials ({' x '.join(axes)}, per {per}), more than the "
                             f"limit {MAX_TRIALS:,}: split the grid")
        return self


def trial_count(grid: Grid) -> int:
    """The number of trials ``expand`` makes, from the axes' lengths alone (nothing expanded)."""
    per_dataset = math.prod(len(getattr(grid, a)) for a in AXES) * (grid.replicates or 1) * len(iteration_values(grid))
    return sum(per_dataset * len(dataset_resamplers(grid, d)) * len(sequence_axes(grid, d)) for d in grid.datasets)


def iteration_values(grid: Grid) -> list[int]:
    """The grid's iterations as an axis: its list, or its one number."""
    return [grid.iterations] if isinstance(grid.iterations, int) else grid.iterations


def dataset_sequence(grid: Grid, dataset: DatasetSpec) -> SequenceSpec | None:
    """A tracking grid's sequence settings for a dataset: the grid's, then the dataset's own; None: no tracking."""
    if grid.sequence is None:
        return None
    return SequenceSpec(**(grid.sequence.model_dump() | (dataset.sequence or {})))


def sequence_axes(grid: Grid, dataset: DatasetSpec) -> list[dict | None]:
    """Every sequence a dataset's trials track for each budget: a trial's sequence settings
    (:func:`sequence_settings`, less the replicate) per combination of the sequence axes; [None]
    in a grid that tracks nothing."""
    spec = dataset_sequence(grid, dataset)
    if spec is None:
        return [None]
    shared = spec.model_dump(exclude=set(SEQUENCE_AXES))
    return [shared | dict(zip(SEQUENCE_AXES, values))
            for values in itertools.product(*(getattr(spec, a) for a in SEQUENCE_AXES))]


def dataset_resamplers(grid: Grid, dataset: DatasetSpec) -> list[str | None]:
    """The resamplers a dataset's trials run: its own, else the grid's, else [None] (unstated: the paper's)."""
    return dataset.resamplers or grid.resamplers or [None]


def grid_replicates(grid: Grid) -> list[int | None]:
    """The replicates every seed runs: 0 .. replicates - 1, else [None] (unstated: the seed's own start)."""
    return [None] if grid.replicates is None else list(range(grid.replicates))
