"""The order rows and columns appear in: the paper's, with anything else appended.

Samplers beyond the paper's six follow them in the order the sampler registry names them, then
any others sorted. Trials of a resampler other than the paper's are shown apart: their sampler
reads "<sampler> / <resampler>" (:func:`by_resampler`), after the sampler's own row, so tables and
figures group by resampler and only the paper's resampler's rows meet the paper's figures.
"""

from __future__ import annotations

import pandas as pd

from nerfloc_core.localise.resamplers import PAPER_RESAMPLER, RESAMPLERS
from nerfloc_core.localise.samplers import SAMPLERS

PAPER_ORDER = {
    "mode": ["patch", "pixel"],
    "sampler": ["ORB", "ORBrand", "randfix", "rand", "MSER", "MSERrand"],
    "dataset": ["lego", "drums", "chair", "fern", "flower"],
}
KEYS = ["mode", "sampler", "dataset"]
RESAMPLER_SEPARATOR = " / "
SAMPLER_ORDER = PAPER_ORDER["sampler"] + [name for name in SAMPLERS if name not in PAPER_ORDER["sampler"]]
RESAMPLER_ORDER = list(RESAMPLERS)


def rank(value: str, known: list[str]) -> tuple[int, str]:
    """Sort key: a known value's position, an unknown value after every known one (alphabetical)."""
    return (known.index(value), "") if value in known else (len(known), value)


def sampler_rank(label: str) -> tuple:
    """Sort key of a sampler row, "<sampler>" or "<sampler> / <resampler>"."""
    sampler, _, resampler = label.partition(RESAMPLER_SEPARATOR)
    return rank(sampler, SAMPLER_ORDER) + rank(resampler or PAPER_RESAMPLER, RESAMPLER_ORDER)


def categories(column: str, values: set[str]) -> list[str]:
    if column == "sampler":
        return sorted(values, key=sampler_rank)
    known = PAPER_ORDER[column]
    return known + sorted(values - set(known))


def ordered(frame: pd.DataFrame) -> pd.DataFrame:
    """`frame` with mode, sampler and dataset as ordered categoricals (paper order, then others)."""
    frame = frame.copy()
    for column in PAPER_ORDER:
        if column in frame:
            values = frame[column].astype(str)
            present = set(values) | set(PAPER_ORDER[column])
            frame[column] = pd.Categorical(values, categories=categories(column, present), ordered=True)
    return frame


def resamplers(trials: pd.DataFrame) -> pd.Series:
    """Each trial's resampler (n,), the paper's where the row has none (written before the column)."""
    if "resampler" not in trials:
        return pd.Series(PAPER_RESAMPLER, index=trials.index)
    return trials["resampler"].fillna(PAPER_RESAMPLER).astype(str)


def by_resampler(trials: pd.DataFrame) -> pd.DataFrame:
    """Trials whose sampler reads "<sampler> / <resampler>" where their resampler is not the
    paper's, so every table and figure groups by both; the paper's resampler's rows unchanged."""
    resampler = resamplers(trials)
    other = resampler != PAPER_RESAMPLER
    if not other.any():
        return trials
    labels = trials["sampler"].astype(str).where(~other, trials["sampler"].astype(str) + RESAMPLER_SEPARATOR + resampler)
    return trials.assign(sampler=labels)
