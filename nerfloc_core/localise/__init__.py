"""Localisation: a trial's configuration (:mod:`.config`), the paper's Algorithm 1 and the trials
that run it (:mod:`.algorithm`), their records (:mod:`.records`), pixel samplers, resamplers, the
likelihood, pose utilities and the metrics. ``python -m nerfloc_core.localise`` runs one trial
(:mod:`nerfloc_core.cli.localise`)."""

from nerfloc_core.localise.algorithm import (DEFAULT_MAX_POINTS_PER_CALL, ParticleSearch, field_device,
                                             load_trial_dataset, localisation_steps, particle_search,
                                             resolve_query_view, run_trial, run_trials_batched, start_trial,
                                             trial_generators)
from nerfloc_core.localise.config import (MODES, QUERY_SPLIT, REPLICATE_STREAM, RESAMPLING, TEN_PERCENT, TrialConfig, describe)
from nerfloc_core.localise.records import IterationRecord, RenderRequest, Trace, TrialResult

__all__ = ["DEFAULT_MAX_POINTS_PER_CALL", "MODES", "QUERY_SPLIT", "REPLICATE_STREAM", "RESAMPLING", "TEN_PERCENT", "IterationRecord", "ParticleSearch", "RenderRequest",
           "Trace", "TrialConfig", "TrialResult", "describe", "field_device", "load_trial_dataset",
           "localisation_steps", "particle_search", "resolve_query_view", "run_trial", "run_trials_batched",
           "start_trial", "trial_generators"]
