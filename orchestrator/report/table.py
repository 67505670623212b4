"""A report table: its numbers (the CSV) and its formatted cells (Markdown, LaTeX, HTML)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from pandas.io.formats.style import Styler

MISSING = "missing"  # no trials behind the cell
NONE_REACHED = "–"  # trials exist, none reached the target (the paper's "-")


@dataclass
class Table:
    name: str  # file stem and HTML id
    title: str
    caption: str
    data: pd.DataFrame  # the numbers, one row per cell (written as CSV)
    display: pd.DataFrame  # formatted cells, laid out as shown
    bold: pd.DataFrame | None = None  # True where a cell is marked best

    def styler(self, escape: str) -> Styler:
        """The display cells styled (best in bold); `escape` is "latex" or "html"."""
        styler = self.display.style.hide(axis="index", names=True)
        if self.bold is not None:
            css = np.where(self.bold.to_numpy(dtype=bool), "font-weight: bold;", "")
            styler = styler.apply(lambda _: css, axis=None)
        formatter = {"latex": _latex_cell, "html": None}[escape]
        return (
            styler.format(formatter, escape=escape)
            .format_index(formatter, escape=escape, axis=0)
            .format_index(formatter, escape=escape, axis=1)
        )

    def to_latex(self) -> str:
        """booktabs LaTeX, best cells in \\bfseries."""
        n_index = self.display.index.nlevels
        return self.styler("latex").to_latex(
            hrules=True,
            convert_css=True,
            caption=_latex_text(f"{self.title}. {self.caption}"),
            label=f"tab:{self.name}",
            position_float="centering",
            column_format="l" * n_index + "c" * self.display.shape[1],
            multirow_align="t",
            multicol_align="c",
        )

    def to_html(self) -> str:
        return self.styler("html").set_uuid(self.name).to_html(table_attributes='class="report"')

    def to_markdown(self) -> str:
        cells = self.display
        if self.bold is not None:
            cells = cells.where(~self.bold.astype(bool), "**" + cells + "**")
        cells = cells.reset_index()
        cells.columns = [_flat(column) for column in cells.columns]
        return f"### {self.title}\n\n{cells.to_markdown(index=False, disable_numparse=True)}\n\n{self.caption}\n"

    def write(self, directory: Path) -> None:
        """`<name>.csv`, `<name>.md` and `<name>.tex` under `directory`."""
        directory.mkdir(parents=True, exist_ok=True)
        self.data.to_csv(directory / f"{self.name}.csv", index=False)
        (directory / f"{self.name}.md").write_text(self.to_markdown())
        (directory / f"{self.name}.tex").write_text("% needs \\usepackage{booktabs,multirow}\n" + self.to_latex())


_LATEX_SYMBOLS = {"±": r"$\pm$", "–": "--", "−": "$-$", "≤": r"$\leq$", "°": r"$^\circ$"}


def _latex_cell(text: str) -> str:
    """A cell already escaped by the Styler: only its symbols become LaTeX."""
    for symbol, latex in _LATEX_SYMBOLS.items():
        text = text.replace(symbol, latex)
    return text


def _latex_text(text: str) -> str:
    """Free text (captions) made safe for LaTeX."""
    for special in "&%#_":
        text = text.replace(special, "\\" + special)
    return _latex_cell(text)


def _flat(column) -> str:
    parts = column if isinstance(column, tuple) else (column,)
    return " ".join(str(part) for part in parts if str(part))
