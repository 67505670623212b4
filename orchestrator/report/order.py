"""The order rows and columns appear in: the paper's, with anything else appended."""

from __future__ import annotations

import pandas as pd

PAPER_ORDER = {
    "mode": ["patch", "pixel"],
    "sampler": ["ORB", "ORBrand", "randfix", "rand", "MSER", "MSERrand"],
    "dataset": ["lego", "drums", "chair", "fern", "flower"],
}
KEYS = ["mode", "sampler", "dataset"]


def ordered(frame: pd.DataFrame) -> pd.DataFrame:
    """`frame` with mode, sampler and dataset as ordered categoricals (paper order, then others sorted)."""
    frame = frame.copy()
    for column, known in PAPER_ORDER.items():
        if column in frame:
            values = frame[column].astype(str)
            others = sorted(set(values) - set(known))
            frame[column] = pd.Categorical(values, categories=known + others, ordered=True)
    return frame
