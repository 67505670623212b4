"""A trial's configuration: :class:`TrialConfig` (everything that defines a trial, checked when
made) and the names its settings take."""

from __future__ import annotations

import difflib
import zlib
from typing import Annotated, Literal

import pydantic
from pydantic import (BaseModel, ConfigDict, NonNegativeFloat, PositiveFloat, PositiveInt, ValidationError, field_validator,
                      model_validator)

from nerfloc_core.localise.likelihood import ERROR_METRICS, PATCH_METRICS
from nerfloc_core.localise.samplers import DEFAULT_ORB_DETECTOR, ORB_SETTINGS, SAMPLERS
from nerfloc_core.scene import SceneDataset

MODES = ("pixel", "patch")
RESAMPLING = ("elite", "weighted")
# Resamplers and the TrialConfig settings each one takes beyond the paper's (a grid states those of
# its trials' resampler only, so adding a setting renames no trial of another resampler).
RESAMPLER_SETTINGS = {"paper": (), "mcl": ("mcl_rotation_deg", "mcl_translation", "mcl_anneal"),
                      "cem_smoothed": ("cem_smoothing",)}
OBJECT_ONLY_RESAMPLERS = ("cem_smoothed",)  # CEM's Gaussian is over spherical particles
QUERY_SPLIT = "test"
TEN_PERCENT = 10.0
REPLICATE_STREAM = zlib.crc32(b"replicate")  # tags the entropy of a replicate's streams


Fraction = Annotated[float, pydantic.Field(gt=0.0, le=1.0)]  # in (0, 1]


class TrialConfig(BaseModel):
    """Everything that defines a trial; plain data, checked when made (a ``ValidationError``, a
    ``ValueError``, names the bad setting; :meth:`check_dataset` checks it against a scene). Only
    ``dataset`` has no default."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    dataset: str
    sampler: str = "MSERrand"  # a name in samplers.SAMPLERS
    mode: Literal[MODES] = "pixel"  # "pixel" | "patch" (3x3 patches around round(n_pixels / 9) centres)
    n_poses: int = 45  # at least n_top
    n_pixels: PositiveInt = 100  # patch mode: at least 9
    n_pts: Annotated[int, pydantic.Field(ge=2)] = 16
    iterations: PositiveInt = 20
    sigma_e: PositiveFloat = 2.0
    colour_scale: PositiveFloat = 255.0  # errors computed on colours * colour_scale
    seed: Annotated[int, pydantic.Field(ge=0, lt=2**32)] = 0
    # an independent start: test view replicate mod n_views and its own pixel and particle stream
    # (None: the seed draws the view and the start, as before replicates existed)
    replicate: Annotated[int, pydantic.Field(ge=0, lt=2**32)] | None = None
    query_view: int | None = None  # index into the test split; else from the replicate, else from the seed
    n_top: PositiveInt = 5  # particles averaged by the metrics
    # The paper's ambiguities, as switches (REPRODUCTION.md measures each):
    error_metric: Literal[ERROR_METRICS] = "mae"  # Eq. 2 as written ("mae"), the text's "mse", or "ssim" (patch mode)
    resampling: Literal[RESAMPLING] = "elite"  # "elite": the resamplers use the weights' ranking only; "weighted": their values too
    orb_detector: Literal[tuple(ORB_SETTINGS)] = DEFAULT_ORB_DETECTOR  # "strongest" of a large low-threshold detection, or "opencv" defaults
    # CEM (object-centric scenes): the elite is the best ceil(fraction * n_poses), at least 2; its
    # deviations are floored at cem_min_std_deg (theta, phi) and cem_min_std_radius (r).
    cem_elite_fraction: Fraction = 0.2
    cem_min_std_deg: NonNegativeFloat = 0.0
    cem_min_std_radius: NonNegativeFloat = 0.0
    # Forward-facing scenes: initial particles are training poses perturbed by these (degrees of
    # rotation about the camera's axes, world translation; standard deviations per component) ...
    init_rotation_deg: float = 5.0
    init_translation: float = 0.1
    # ... and pick-and-perturb keeps the best fraction and perturbs kept poses by these.
    keep_fraction: Fraction = 1.0 / 3.0
    perturb_rotation_deg: float = 2.0
    perturb_translation: float = 0.02
    # Beyond the paper: the resampler ("paper", "mcl" or "cem_smoothed"; RESAMPLER_SETTINGS) ...
    resampler: Literal[tuple(RESAMPLER_SETTINGS)] = "paper"
    # ... MCL's motion noise at the first resampling (object scenes: degrees on theta and phi and
    # units on r; forward-facing: degrees of camera rotation and world translation), multiplied by
    # mcl_anneal at every later one ...
    mcl_rotation_deg: NonNegativeFloat = 5.0
    mcl_translation: NonNegativeFloat = 0.1
    mcl_anneal: Fraction = 0.85
    # ... and the smoothed CEM's alpha: the new mean and variance are alpha x the elite's plus
    # (1 - alpha) x the previous ones.
    cem_smoothing: Fraction = 0.7

    @field_validator("sampler")
    @classmethod
    def _known_sampler(cls, name: str) -> str:
        if name not in SAMPLERS:
            near = difflib.get_close_matches(name, SAMPLERS, n=1, cutoff=0.0)
            raise ValueError(f"unknown sampler {name!r}; did you mean {near[0]!r}? known: {sorted(SAMPLERS)}")
        return name

    @model_validator(mode="after")
    def _consistent(self):
        if self.n_poses < self.n_top:
            raise ValueError(f"n_poses ({self.n_poses}) must be at least n_top ({self.n_top}), the particles averaged")
        if self.mode == "patch" and self.n_pixels < 9:
            raise ValueError(f"patch mode renders 3x3 patches: n_pixels must be at least 9, got {self.n_pixels}")
        if self.error_metric in PATCH_METRICS and self.mode != "patch":
            raise ValueError(f"error_metric {self.error_metric!r} compares 3x3 patches: it needs mode 'patch', "
                             f"not {self.mode!r}")
        return self

    def check_dataset(self, dataset: SceneDataset) -> None:
        """Raise ``ValueError`` where the config does not fit ``dataset`` (its train poses, its kind, the query view)."""
        if "train" not in dataset.poses:
            raise ValueError(f"dataset {dataset.name!r} has no train poses: the particles' range comes from them")
        if self.resampler in OBJECT_ONLY_RESAMPLERS and dataset.kind != "object":
            raise ValueError(f"resampler {self.resampler!r} works on object scenes only; {dataset.name!r} is "
                             f"{dataset.kind}-facing (use 'paper' or 'mcl')")
        n_views = dataset.split(QUERY_SPLIT)[0].shape[0]
        if self.query_view is not None and not 0 <= self.query_view < n_views:
            raise ValueError(f"query_view {self.query_view} is outside the {QUERY_SPLIT} split of "
                             f"{dataset.name!r} (0..{n_views - 1})")


def describe(error: ValidationError) -> str:
    """One line per fault of a settings model (TrialConfig, a grid): the dotted key path and what is wrong."""
    lines = []
    for fault in error.errors():
        key = ".".join(str(part) for part in fault["loc"])
        message = "unknown key" if fault["type"] == "extra_forbidden" else fault["msg"]
        lines.append(f"  {key}: {message}" if key else f"  {message}")
    return "\n".join(lines)
