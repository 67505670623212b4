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
from nerfloc_core.localise.resamplers import PAPER_RESAMPLER, RESAMPLERS, resamplers_for, setting_default
from nerfloc_core.localise.samplers import DEFAULT_ORB_DETECTOR, ORB_SETTINGS, SAMPLERS
from nerfloc_core.scene import SceneDataset

MODES = ("pixel", "patch")
RESAMPLING = ("elite", "weighted")
QUERY_SPLIT = "test"
TEN_PERCENT = 10.0
REPLICATE_STREAM = zlib.crc32(b"replicate")  # tags the entropy of a replicate's streams


Fraction = Annotated[float, pydantic.Field(gt=0.0, le=1.0)]  # in (0, 1]


class TrialConfig(BaseModel):
    """Everything that defines a trial; plain data, checked when made (a ``ValidationError``, a
    ``ValueError``, names the bad setting; :meth:`check_dataset` checks it against a scene). Only
    ``dataset`` has no default."""

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)  # docstrings: the --help texts

    dataset: str
    """scene name: lego, fern, procedural, ..."""
    sampler: str = "MSERrand"
    """pixel sampler, a name in nerfloc_core.localise.samplers.SAMPLERS"""
    mode: Literal[MODES] = "pixel"
    """'pixel': single pixels; 'patch': 3x3 patches around round(n_pixels / 9) centres"""
    n_poses: int = 45
    """particles (pose hypotheses); at least n_top"""
    n_pixels: PositiveInt = 100
    """pixels rendered per particle and iteration (patch mode: at least 9)"""
    n_pts: Annotated[int, pydantic.Field(ge=2)] = 16
    """samples per ray (N_pts)"""
    iterations: PositiveInt = 20
    """iterations of Algorithm 1"""
    sigma_e: PositiveFloat = 2.0
    """the likelihood's scale: w = exp(-e_ave / sigma_e) (Eq. 3)"""
    colour_scale: PositiveFloat = 255.0
    """errors are computed on colours x colour_scale"""
    seed: Annotated[int, pydantic.Field(ge=0, lt=2**32)] = 0
    """seed of the trial's query view, pixels and particles"""
    replicate: Annotated[int, pydantic.Field(ge=0, lt=2**32)] | None = None
    """an independent start: test view replicate mod n_views and its own pixel and particle stream (unset: the
    seed draws the view and the start, as before replicates existed)"""
    query_view: int | None = None
    """index into the test split (unset: from the replicate, else from the seed)"""
    n_top: PositiveInt = 5
    """best particles averaged by the metrics"""
    # The paper's ambiguities, as switches (REPRODUCTION.md measures each):
    error_metric: Literal[ERROR_METRICS] = "mae"
    """Eq. 2 as written ('mae'), the text's 'mse', or 'ssim' (patch mode)"""
    resampling: Literal[RESAMPLING] = "elite"
    """'elite': the resamplers use the weights' ranking only; 'weighted': their values too"""
    orb_detector: Literal[tuple(ORB_SETTINGS)] = DEFAULT_ORB_DETECTOR
    """ORB: 'strongest' of a large low-threshold detection, or 'opencv' defaults"""
    # CEM (object-centric scenes):
    cem_elite_fraction: Fraction = 0.2
    """CEM: the elite is the best ceil(fraction x n_poses) particles, at least 2"""
    cem_min_std_deg: NonNegativeFloat = 0.0
    """CEM: floor of the elite's theta and phi deviations, degrees"""
    cem_min_std_radius: NonNegativeFloat = 0.0
    """CEM: floor of the elite's radius deviation"""
    # Forward-facing scenes: the start, and pick-and-perturb:
    init_rotation_deg: float = 5.0
    """forward-facing: the initial particles are train poses rotated about the camera's axes by this standard
    deviation, degrees"""
    init_translation: float = 0.1
    """forward-facing: standard deviation of the initial particles' world translation, per component"""
    keep_fraction: Fraction = 1.0 / 3.0
    """pick-and-perturb: the best fraction of the particles kept"""
    perturb_rotation_deg: float = 2.0
    """pick-and-perturb: rotation standard deviation of the kept poses' perturbations, degrees"""
    perturb_translation: float = 0.02
    """pick-and-perturb: translation standard deviation of the kept poses' perturbations"""
    # Beyond the paper (resamplers.RESAMPLERS):
    resampler: Literal[tuple(RESAMPLERS)] = PAPER_RESAMPLER
    """'paper' (CEM on object scenes, pick-and-perturb on forward-facing ones), 'mcl' (Monte Carlo localisation)
    or 'cem_smoothed' (object scenes)"""
    mcl_rotation_deg: NonNegativeFloat = setting_default("mcl_rotation_deg")
    """MCL: rotation noise at the first resampling (object scenes: degrees on theta and phi; forward-facing:
    degrees of camera rotation)"""
    mcl_translation: NonNegativeFloat = setting_default("mcl_translation")
    """MCL: translation noise at the first resampling (object scenes: units on r; forward-facing: world
    translation)"""
    mcl_anneal: Fraction = setting_default("mcl_anneal")
    """MCL: the noise is multiplied by this at every later resampling"""
    cem_smoothing: Fraction = setting_default("cem_smoothing")
    """smoothed CEM: the new mean and variance are alpha x the elite's plus (1 - alpha) x the previous ones"""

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
        kinds = RESAMPLERS[self.resampler].kinds
        if dataset.kind not in kinds:
            fitting = " or ".join(repr(name) for name in resamplers_for(dataset.kind))
            raise ValueError(f"resampler {self.resampler!r} works on {' and '.join(kinds)} scenes only; "
                             f"{dataset.name!r} is {dataset.kind}-facing (use {fitting})")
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
