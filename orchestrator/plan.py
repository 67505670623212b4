"""What a launch will do, worked out before anything starts: the grid, its trials, the datasets
missing under the data root, where results and fields go."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import yaml

from nerfloc_core.datasets import resolve_data_root
from orchestrator.exits import LaunchError
from orchestrator.grid import Grid, TrialSpec, expand, load_grid


@dataclass
class Plan:
    """What a launch will do, worked out before anything starts."""

    grid: Grid
    grid_text: str
    trials: list[TrialSpec]
    missing: list[str]  # datasets not found under the data root
    data_root: str
    results: str
    models: str

    def lines(self, done: int, untrained: list[str]) -> list[str]:
        """The dry run's first lines: the grid's trials, datasets and field, forward passes, data and results."""
        grid = self.grid
        fields = "no training (procedural)" if grid.field.procedural else \
            f"to train: {', '.join(untrained) or 'none'} (cache: {self.models})"
        return [f"grid {grid.name}: {len(self.trials):,} trials",
                f"  datasets: {', '.join(d.name for d in grid.datasets)}; field: {grid.field.type}, {fields}",
                f"  forward passes: {sum(t.forward_passes for t in self.trials):.3e} in total",
                f"  data root: {self.data_root}",
                f"  missing datasets: {', '.join(self.missing) if self.missing else 'none'}",
                f"  results: {self.results} ({done:,} trials already done)"]


def make_plan(args: argparse.Namespace) -> Plan:
    grid = load_grid(args.grid, args.set)
    data_root = str(resolve_data_root(args.data_root, grid.data_root).resolve())
    missing = [d.name for d in grid.datasets if d.folder and not (Path(data_root) / d.folder).is_dir()]
    results = args.results or grid.results.dir or f"results/{grid.name}"
    for what, location in (("results", results), ("models", args.models or grid.results.models)):
        if str(location).lower().startswith("memory://"):
            raise LaunchError(f"{what} location {location} is in the launch's own memory: it would vanish when the "
                              "launch ends; give a path or a persistent URI (file://, s3://, gs://, hdfs://)")
    return Plan(grid=grid, grid_text=yaml.safe_dump(grid.model_dump(), sort_keys=False), trials=expand(grid),
                missing=missing, data_root=data_root, results=results,
                models=args.models or grid.results.models)
