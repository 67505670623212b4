"""A grid expanded into its trials: every combination of the axes is one :class:`TrialSpec`.

``iterations`` is one number shared by every trial, or a list: then an axis like the others.
A tracking trial (a grid with ``sequence``) also hashes its sequence settings into its id
(:func:`~orchestrator.grid.schema.sequence_axes`); grids without ``sequence`` hash nothing new,
so they keep their trial ids. Replicate r of a tracking grid is an independent sequence: it
starts at test view ``start_view + r`` (``views``: at the ``start_view + r``-th view) and its
frames draw their pixels and particles as replicates ``r * REPLICATE_STRIDE + k`` of the seed.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from pydantic import ValidationError

from nerfloc_core.localise import TrialConfig, describe
from orchestrator.grid.identity import canonical_hash, field_key, with_resampler_settings, with_sampler_settings
from orchestrator.grid.schema import (AXIS_SETTINGS, DatasetSpec, Grid, dataset_resamplers, grid_replicates,
                                      iteration_values, sequence_axes)

# The largest trial a worker is given: rays per iteration (n_poses x n_pixels; each (n_poses, n_pixels, 3)
# float32 tensor is 200 MB at the limit) and samples per ray. The full grid's largest is 100 x 1000 x 64.
MAX_RAYS_PER_ITERATION, MAX_PTS = 2**24, 4096


@dataclass(frozen=True)
class TrialSpec:
    """One trial: its id, the dataset it runs on, the field identity, its TrialConfig, and the
    settings as the grid states them (``params``: what the id hashes and ``params_json`` records)."""

    trial_id: str
    dataset: DatasetSpec
    field_key: str
    config: TrialConfig
    params: dict  # keyword arguments of ``config``, as the grid states them
    sequence: dict | None = None  # a tracking trial's sequence settings (SequenceSpec's, one value per axis)

    @property
    def work(self) -> dict:
        """What a worker is given: the params, and a tracking trial's sequence under ``sequence``."""
        return self.params if self.sequence is None else {**self.params, "sequence": self.sequence}

    @property
    def frame_passes(self) -> list[int]:
        """Field queries of each localisation the trial makes (poses x pixels x points x iterations):
        one, or one per frame of its sequence (the first frame at ``first_iterations``)."""
        c = self.config
        per_iteration = c.n_poses * c.n_pixels * c.n_pts
        if self.sequence is None:
            return [per_iteration * c.iterations]
        first = self.sequence["first_iterations"] or c.iterations
        return [per_iteration * first] + [per_iteration * c.iterations] * (self.sequence["length"] - 1)

    @property
    def forward_passes(self) -> int:
        """Field queries the trial will make, over all its frames."""
        return sum(self.frame_passes)


class InvalidTrial(ValueError):
    """A trial whose settings make no TrialConfig, or one larger than a worker is given."""

    def __init__(self, params: dict, reason: str):
        super().__init__(f"trial {params}:\n{reason}")
        self.params, self.reason = params, reason


def trial_config(params: dict) -> TrialConfig:
    """The TrialConfig of a trial's stated settings, or InvalidTrial saying what is wrong."""
    try:
        config = TrialConfig(**params)
        check_size(config)
    except ValidationError as error:
        raise InvalidTrial(params, describe(error)) from error
    except ValueError as error:
        raise InvalidTrial(params, f"  {error}") from error
    return config


def check_size(config: TrialConfig) -> None:
    """ValueError naming the limit when a trial is larger than a worker is given."""
    rays = config.n_poses * config.n_pixels
    if rays > MAX_RAYS_PER_ITERATION:
        raise ValueError(f"n_poses x n_pixels = {rays:,} rays per iteration is more than the limit "
                         f"{MAX_RAYS_PER_ITERATION:,}: lower n_poses or n_pixels")
    if config.n_pts > MAX_PTS:
        raise ValueError(f"n_pts {config.n_pts:,} is more than the limit {MAX_PTS:,} samples per ray")


def expand(grid: Grid) -> list[TrialSpec]:
    """Every trial of the grid, grouped by dataset, in a stable order (InvalidTrial for one whose
    settings make no TrialConfig a worker is given)."""
    trials = []
    for dataset in grid.datasets:
        key = field_key(grid, dataset)
        axes = [getattr(grid, a) for a in AXIS_SETTINGS] + [grid_replicates(grid), dataset_resamplers(grid, dataset),
                                                            iteration_values(grid), sequence_axes(grid, dataset)]
        for *values, replicate, resampler, iterations, sequence in itertools.product(*axes):
            params = {
                "dataset": dataset.name, **dict(zip(AXIS_SETTINGS.values(), values)), "iterations": iterations,
                "sigma_e": grid.sigma_e, **grid.trial, **dataset.trial,
                **({} if replicate is None else {"replicate": replicate}),
                **({} if resampler is None else {"resampler": resampler}),
            }
            params = with_resampler_settings(with_sampler_settings(params))
            identity = {"params": params, "field": key} | ({} if sequence is None else {"sequence": sequence})
            trials.append(TrialSpec(canonical_hash(identity), dataset, key, trial_config(params), params, sequence))
    return trials
