"""Grid YAML files: a pydantic schema checked on load, expansion into trials, stable trial ids.

A grid names its axes (datasets, samplers, modes, n_poses, n_pixels, n_pts, seeds) and the
settings shared by every trial (iterations, sigma_e, further trial settings, the field, the
resources per trial, where results go, MLflow). Every combination of the axes is one trial.

A trial's id is a hash of its full configuration as the grid states it (every axis value and
shared setting, plus the field's identity), so the same trial in a later launch has the same id.
Sampler settings (``orb_detector``) are the exception: a trial states those its sampler takes,
at the sampler's default where the grid is silent, and drops the others. So ORB trials name
the detector they ran, and setting it renames no rand trial. Resamplers likewise: a grid's
optional ``resamplers`` axis (or a dataset's own) gives each trial a ``resampler``; a trial states
the settings of its resampler only (``mcl_*`` for "mcl"), and the paper's resampler is never
stated, so grids written before the axis keep their trial ids.

``iterations`` is one number shared by every trial, or a list: then an axis like the others.

A grid with a ``sequence`` mapping is a *tracking grid*: each trial tracks one sequence of frames
(:mod:`nerfloc_core.track`), every frame a trial of the axes' budget (poses, pixels, points,
iterations), later frames started from the motion model. Its ``length``, ``motion_rotation_deg``
and ``motion_translation`` are axes too; a dataset's own ``sequence`` mapping changes its other
settings (``kind: views`` for a scene whose photos are a sequence). A tracking trial's id also
hashes its sequence settings (:func:`sequence_settings`); grids without ``sequence`` hash nothing
new, so they keep their trial ids. Replicate r of a tracking grid is an independent sequence: it
starts at test view ``start_view + r`` (``views``: at the ``start_view + r``-th view) and its
frames draw their pixels and particles as replicates ``r * REPLICATE_STRIDE + k`` of the seed.
"""

from __future__ import annotations

import hashlib
import inspect
import itertools
import json
import math
from collections.abc import Hashable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (AfterValidator, BaseModel, ConfigDict, Field, ValidationError, create_model, field_validator,
                      model_serializer, model_validator)

from nerfloc_core.localise import MODES, TrialConfig, describe
from nerfloc_core.localise.resamplers import PAPER_RESAMPLER, RESAMPLERS as RESAMPLER_REGISTRY
from nerfloc_core.localise.samplers import SAMPLERS as SAMPLER_REGISTRY
from nerfloc_core.localise.samplers import sampler_settings
from nerfloc_core.train import TrainConfig

SAMPLERS = tuple(SAMPLER_REGISTRY)
RESAMPLERS = tuple(RESAMPLER_REGISTRY)
DEFAULT_FOLDERS = {"blender": "nerf_synthetic", "llff": "nerf_llff_data", "nerfstudio": "nerfstudio"}
AXES = ("samplers", "modes", "n_poses", "n_pixels", "n_pts", "seeds")
# TrialConfig keys that come from the grid's own axes and settings (never from `trial:`).
TRIAL_KEYS_FROM_GRID = ("dataset", "sampler", "mode", "n_poses", "n_pixels", "n_pts", "seed", "replicate", "iterations",
                        "sigma_e")

PositiveInt = Annotated[int, Field(gt=0)]
MAX_GRID_BYTES = 1_000_000  # a grid file is a few kB; the full grid is under 2 kB
# The largest trial a worker is given: rays per iteration (n_poses x n_pixels; each (n_poses, n_pixels, 3)
# float32 tensor is 200 MB at the limit) and samples per ray. The full grid's largest is 100 x 1000 x 64.
MAX_RAYS_PER_ITERATION, MAX_PTS = 2**24, 4096
STALL_SECONDS = 600.0  # a launch in which no worker was placed and no call returned for this long says why
MAX_GRID_NODES = 100_000  # YAML nodes of a grid with its aliases expanded (an alias bomb expands to billions)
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


class GridError(ValueError):
    """A grid file that cannot be used; the message names the file and the faulty key."""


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
    format: Literal["blender", "llff", "nerfstudio", "procedural"]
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
        return self.path or f"{DEFAULT_FOLDERS[self.format]}/{self.name}"

    @property
    def forward_facing(self) -> bool:
        """Whether the scene is forward-facing (LLFF, the forward procedural scene), as its loader says."""
        return self.format == "llff" or (self.format == "procedural" and self.name.endswith("_forward"))


class FieldSpec(Strict):
    """Which radiance field each dataset is localised in.

    ``exact``: the procedural scene's analytic field (no training). ``grid``: a field trained by
    ``nerfloc_core.train.train_field`` with the ``train`` settings (a launch stage, cached).
    ``checkpoint``: a saved field, ``checkpoint`` is a path template with ``{dataset}``.
    """

    type: Literal["grid", "exact", "checkpoint"] = "grid"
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
    def _exact_field_needs_procedural(self):
        if self.field.type == "exact":
            real = [d.name for d in self.datasets if d.format != "procedural"]
            if real:
                raise ValueError(f"field type 'exact' exists only for procedural scenes, not {real}")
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


@dataclass(frozen=True)
class TrialSpec:
    """One trial: its id, the dataset it runs on, the field identity and the TrialConfig settings."""

    trial_id: str
    dataset: DatasetSpec
    field_key: str
    params: dict  # keyword arguments of nerfloc_core.localise.TrialConfig, as the grid states them
    sequence: dict | None = None  # a tracking trial's sequence settings (SequenceSpec's, one value per axis)

    @property
    def config(self) -> TrialConfig:
        return TrialConfig(**self.params)

    @property
    def work(self) -> dict:
        """What a worker is given: the params, and a tracking trial's sequence under ``sequence``."""
        return self.params if self.sequence is None else {**self.params, "sequence": self.sequence}

    @property
    def frame_passes(self) -> list[int]:
        """Field queries of each localisation the trial makes (poses x pixels x points x iterations):
        one, or one per frame of its sequence (the first frame at ``first_iterations``)."""
        p = self.params
        per_iteration = p["n_poses"] * p["n_pixels"] * p["n_pts"]
        if self.sequence is None:
            return [per_iteration * p["iterations"]]
        first = self.sequence["first_iterations"] or p["iterations"]
        return [per_iteration * first] + [per_iteration * p["iterations"]] * (self.sequence["length"] - 1)

    @property
    def forward_passes(self) -> int:
        """Field queries the trial will make, over all its frames."""
        return sum(self.frame_passes)


def load_grid(path: str | Path, overrides: list[str] = ()) -> Grid:
    """Read and validate a grid file, with ``key.sub=value`` overrides (values in YAML syntax,
    e.g. ``field.train.minutes=0.5``); any fault raises GridError naming the file and the key."""
    path = Path(path)
    raw = parse_yaml(read_grid_text(path), f"{path}: the file ")
    if not isinstance(raw, dict):
        raise GridError(f"{path}: a grid file must be a mapping of keys, got {type(raw).__name__}")
    for override in overrides:
        apply_override(raw, override, path)
    try:
        grid = Grid.model_validate(raw)
    except ValidationError as error:
        raise GridError(f"{path}: invalid grid:\n{describe(error)}") from error
    check_settings(grid, path)
    return grid


def read_grid_text(path: Path) -> str:
    try:
        with path.open("rb") as stream:
            data = stream.read(MAX_GRID_BYTES + 1)
    except OSError as error:
        raise GridError(f"{path}: cannot read grid file: {error.strerror}") from error
    if len(data) > MAX_GRID_BYTES:
        raise GridError(f"{path}: larger than {MAX_GRID_BYTES:,} bytes: not a grid file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise GridError(f"{path}: not UTF-8 text (byte {error.start}): save the grid file as UTF-8") from error


def apply_override(raw: dict, override: str, path: Path) -> None:
    """Set ``a.b.c=value`` in the raw grid mapping (creating mappings on the way)."""
    key, sep, value = override.partition("=")
    if not sep or not key:
        raise GridError(f"{path}: override {override!r} is not of the form key.sub=value")
    *parents, last = key.split(".")
    target = raw
    for part in parents:
        target = target.setdefault(part, {})
        if not isinstance(target, dict):
            raise GridError(f"{path}: override {override!r}: {part} is not a mapping")
    target[last] = parse_yaml(value, f"{path}: override {override!r}: value ")


class GridLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses a key repeated in one mapping (plain PyYAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        first_lines = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, Hashable):
                continue  # SafeLoader reports an unhashable key itself
            if key in first_lines:
                raise yaml.constructor.ConstructorError(
                    None, None, f"repeated key {key!r} (first on line {first_lines[key] + 1})", key_node.start_mark)
            first_lines[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


def expanded_size(node, sizes: dict) -> int:
    """Nodes of a composed YAML tree with every alias expanded (an alias is the node it names, so
    shared nodes count once per use); linear in the distinct nodes."""
    if id(node) not in sizes:
        children = node.value if isinstance(node, yaml.SequenceNode) else \
            [n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode) else []
        sizes[id(node)] = 1 + sum(expanded_size(child, sizes) for child in children)
    return sizes[id(node)]


def parse_yaml(text: str, where: str):
    """The value of a YAML text (grid file or override), or GridError: invalid YAML, a repeated key,
    or more than MAX_GRID_NODES nodes once its aliases are expanded."""
    loader = GridLoader(text)
    try:
        node = loader.get_single_node()
        if node is not None and expanded_size(node, {}) > MAX_GRID_NODES:
            raise GridError(f"{where}expands to more than {MAX_GRID_NODES:,} YAML nodes through its aliases "
                            "(&anchor / *alias): not a grid")
        return None if node is None else loader.construct_document(node)
    except yaml.YAMLError as error:
        raise GridError(f"{where}is not valid YAML: {error}") from error
    except RecursionError as error:
        raise GridError(f"{where}is nested too deeply to be a grid") from error
    finally:
        loader.dispose()


def check_settings(grid: Grid, path: Path) -> None:
    """Every dataset's training settings must make a TrainConfig, its options be its loader's, and
    every trial's settings make a TrialConfig of a size a worker is given."""
    for i, dataset in enumerate(grid.datasets):
        if dataset.train and grid.field.type != "grid":
            raise GridError(f"{path}: invalid grid:\n  datasets[{i}].train: training settings need field type 'grid', "
                            f"not {grid.field.type!r}")
        known = loader_options(dataset.format)
        unknown = sorted(set(dataset.options) - known)
        if unknown:
            raise GridError(f"{path}: invalid grid:\n  datasets[{i}].options.{unknown[0]}: not an option of the "
                            f"{dataset.format} loader (known: {sorted(known)})")
        if grid.field.type == "grid":
            try:
                TrainConfig(**train_settings(grid, dataset))
            except ValidationError as error:
                raise GridError(f"{path}: invalid grid: the training settings of dataset {dataset.name!r} (field.train, "
                                f"then datasets[{i}].train):\n{describe(error)}") from error
    for trial in expand(grid):
        try:
            check_size(trial.config)
        except ValueError as error:
            text = describe(error) if isinstance(error, ValidationError) else f"  {error}"
            raise GridError(f"{path}: invalid grid: trial {trial.params}:\n{text}") from error


def check_size(config: TrialConfig) -> None:
    """ValueError naming the limit when a trial is larger than a worker is given."""
    rays = config.n_poses * config.n_pixels
    if rays > MAX_RAYS_PER_ITERATION:
        raise ValueError(f"n_poses x n_pixels = {rays:,} rays per iteration is more than the limit "
                         f"{MAX_RAYS_PER_ITERATION:,}: lower n_poses or n_pixels")
    if config.n_pts > MAX_PTS:
        raise ValueError(f"n_pts {config.n_pts:,} is more than the limit {MAX_PTS:,} samples per ray")


def loader_options(format: str) -> set[str]:
    """The options a dataset entry may pass to its format's loader (its keyword arguments)."""
    from nerfloc_core.datasets import LOADERS
    from nerfloc_core.datasets.procedural import load_procedural

    loader = {**LOADERS, "procedural": load_procedural}[format]
    return set(inspect.signature(loader).parameters) - {"path", "forward"}  # given by the loader's caller


def canonical_hash(value: Any, length: int = 16) -> str:
    """A hex digest of a plain-data value, independent of key order."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:length]


def train_settings(grid: Grid, dataset: DatasetSpec) -> dict[str, Any]:
    """The TrainConfig settings of a dataset's grid field: ``field.train``, then the dataset's own ``train``."""
    return {**grid.field.train, **dataset.train}


def field_key(grid: Grid, dataset: DatasetSpec) -> str:
    """The identity of the field a dataset's trials run in: the dataset and the field settings."""
    described = dataset.model_dump(exclude={"train", "trial", "image_size", "resamplers", "sequence"})  # the same keys as before datasets had settings
    field = grid.field.model_dump() | {"train": train_settings(grid, dataset)}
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


def expand(grid: Grid) -> list[TrialSpec]:
    """Every trial of the grid, grouped by dataset, in a stable order."""
    trials = []
    for dataset in grid.datasets:
        key = field_key(grid, dataset)
        axes = [getattr(grid, a) for a in AXES] + [grid_replicates(grid), dataset_resamplers(grid, dataset),
                                                   iteration_values(grid), sequence_axes(grid, dataset)]
        for sampler, mode, n_poses, n_pixels, n_pts, seed, replicate, resampler, iterations, sequence in \
                itertools.product(*axes):
            params = {
                "dataset": dataset.name, "sampler": sampler, "mode": mode, "n_poses": n_poses,
                "n_pixels": n_pixels, "n_pts": n_pts, "seed": seed, "iterations": iterations,
                "sigma_e": grid.sigma_e, **grid.trial, **dataset.trial,
                **({} if replicate is None else {"replicate": replicate}),
                **({} if resampler is None else {"resampler": resampler}),
            }
            params = with_resampler_settings(with_sampler_settings(params))
            identity = {"params": params, "field": key} | ({} if sequence is None else {"sequence": sequence})
            trials.append(TrialSpec(canonical_hash(identity), dataset, key, params, sequence))
    return trials
