"""Reading a grid file: bounded YAML (no repeated keys, no alias bombs), ``--set`` overrides,
the schema's checks and the checks across settings; every fault a GridError naming file and key."""

from __future__ import annotations

import inspect
from collections.abc import Hashable
from pathlib import Path

import yaml
from pydantic import ValidationError

from nerfloc_core.datasets import format_loader
from nerfloc_core.localise import describe
from nerfloc_core.train import TrainConfig
from orchestrator.grid.identity import train_settings
from orchestrator.grid.schema import Grid
from orchestrator.grid.trials import InvalidTrial, expand

MAX_GRID_BYTES = 1_000_000  # a grid file is a few kB; the full grid is under 2 kB
MAX_GRID_NODES = 100_000  # YAML nodes of a grid with its aliases expanded (an alias bomb expands to billions)


class GridError(ValueError):
    """A grid file that cannot be used; the message names the file and the faulty key."""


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
    try:
        expand(grid)
    except InvalidTrial as error:
        raise GridError(f"{path}: invalid grid: {error}") from error


def loader_options(format: str) -> set[str]:
    """The options a dataset entry may pass to its format's loader (its keyword arguments)."""
    return set(inspect.signature(format_loader(format)).parameters) - {"path", "forward"}  # given by the loader's caller

