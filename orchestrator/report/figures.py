"""The paper's figures from trial rows: error heatmaps per N_pts (Figures "16pt"/"64pt"),
convergence curves, and the likelihood study's curves. Each function returns matplotlib Figures
(object API, no pyplot state), saved by the caller."""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from orchestrator.report.order import PAPER_ORDER, ordered

LINESTYLE = {"pixel": "-", "patch": "--"}


def sampler_colour(sampler: str) -> str:
    """A fixed colour per sampler, the same in every figure."""
    known = PAPER_ORDER["sampler"]
    index = known.index(sampler) if sampler in known else len(known) + sum(map(ord, sampler)) % 4
    return f"C{index}"


def heatmap_cells(trials: pd.DataFrame) -> pd.Series:
    """Mean final error per (n_pts, dataset, mode, sampler, n_poses, n_pixels) over seeds."""
    keys = ["n_pts", "dataset", "mode", "sampler", "n_poses", "n_pixels"]
    return ordered(trials).groupby(keys, observed=True)["error_pct"].mean()


def heatmaps(trials: pd.DataFrame) -> dict[int, Figure]:
    """One figure per N_pts: a panel per dataset, rows (mode, sampler), columns (N_poses, N_pixels).

    All panels of all figures share one colour scale (0 to the largest cell).
    """
    cells = heatmap_cells(trials)
    rows = cells.index.droplevel(["n_pts", "dataset", "n_poses", "n_pixels"]).unique().sort_values()
    columns = cells.index.droplevel(["n_pts", "dataset", "mode", "sampler"]).unique().sort_values()
    vmax = float(cells.max())
    figures = {}
    for n_pts, at_pts in cells.groupby(level="n_pts"):
        datasets = at_pts.index.get_level_values("dataset").unique().sort_values()
        figure = Figure(figsize=(max(6.0, 0.5 * len(columns) + 3), (0.3 * len(rows) + 1.2) * len(datasets)),
                        layout="constrained")  # fmt: skip
        axes = figure.subplots(len(datasets), 1, squeeze=False)[:, 0]
        for ax, dataset in zip(axes, datasets):
            matrix = at_pts.xs((n_pts, dataset), level=["n_pts", "dataset"]).unstack(["n_poses", "n_pixels"])
            image = _heatmap(ax, matrix.reindex(index=rows, columns=columns), vmax)
            ax.set_title(f"{dataset}, {n_pts} points per ray")
        figure.colorbar(image, ax=list(axes), label="final pose error (%)", shrink=0.8)
        figures[int(n_pts)] = figure
    return figures


def _heatmap(ax, matrix: pd.DataFrame, vmax: float):
    image = ax.imshow(matrix.to_numpy(dtype=float), vmin=0, vmax=vmax, cmap="viridis", aspect="auto")
    ax.set_yticks(range(len(matrix.index)), [f"{mode} {sampler}" for mode, sampler in matrix.index])
    ax.set_xticks(range(len(matrix.columns)), [f"{poses}/{pixels}" for poses, pixels in matrix.columns],
                  rotation=90)  # fmt: skip
    ax.set_xlabel("N_poses / N_pixels")
    modes = matrix.index.get_level_values("mode")
    for row in np.flatnonzero(modes[1:] != modes[:-1]):
        ax.axhline(row + 0.5, color="red", linewidth=1.5)
    poses = matrix.columns.get_level_values("n_poses")
    for column in np.flatnonzero(poses[1:] != poses[:-1]):
        ax.axvline(column + 0.5, color="red", linewidth=0.8)
    if matrix.size <= 400:
        for (row, column), value in np.ndenumerate(matrix.to_numpy(dtype=float)):
            if np.isfinite(value):
                ax.text(column, row, f"{value:.0f}", ha="center", va="center", fontsize=7,
                        color="white" if value < 0.6 * vmax else "black")  # fmt: skip
    return image


def convergence(trials: pd.DataFrame, iterations: pd.DataFrame) -> Figure:
    """Mean error per iteration against the iteration (top) and against the mean cumulative
    forward passes spent by then (bottom), a line per (mode, sampler), a column per dataset."""
    labels = ordered(trials)[["trial_id", "dataset", "mode", "sampler"]]
    curves = iterations.merge(labels, on="trial_id")
    means = curves.groupby(["dataset", "mode", "sampler", "iteration"], observed=True)[
        ["error_pct", "cumulative_forward_passes"]
    ].mean()
    datasets = means.index.get_level_values("dataset").unique().sort_values()
    figure = Figure(figsize=(3.6 * len(datasets) + 2.5, 6.5), layout="constrained")
    axes = figure.subplots(2, len(datasets), squeeze=False)
    for column, dataset in enumerate(datasets):
        for (mode, sampler), line in means.loc[dataset].groupby(level=["mode", "sampler"], observed=True):
            style = {"color": sampler_colour(sampler), "linestyle": LINESTYLE.get(mode, ":"), "label": f"{mode} {sampler}"}
            iteration = line.index.get_level_values("iteration")
            axes[0, column].plot(iteration, line["error_pct"].to_numpy(), **style)
            axes[1, column].plot(line["cumulative_forward_passes"].to_numpy(), line["error_pct"].to_numpy(), **style)
        axes[0, column].set(title=dataset, xlabel="iteration", ylabel="mean pose error (%)")
        axes[1, column].set(xscale="log", xlabel="mean cumulative forward passes", ylabel="mean pose error (%)")
        axes[1, column].xaxis.set_minor_formatter(NullFormatter())  # minor labels overlap on short ranges
    figure.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside right upper", fontsize=8)
    return figure


def likelihood_curves(study: pd.DataFrame) -> Figure:
    """The likelihood study (`nerfloc_core.likelihood_study`'s CSV: sampler, axis, angle_deg, error,
    likelihood, n_pixels; `source` = file): the error e_ave (top) and the likelihood (bottom, log
    scale) against the rotation angle, a column per (file, axis), a line per sampler."""
    study = ordered(study)
    columns = list(study.groupby(["source", "axis"]).groups)
    figure = Figure(figsize=(4.5 * len(columns) + 2.5, 6.5), layout="constrained")
    panels = figure.subplots(2, len(columns), squeeze=False)
    for column, (source, axis) in enumerate(columns):
        rows = study[(study["source"] == source) & (study["axis"] == axis)]
        for sampler, line in rows.groupby("sampler", observed=True):
            curve = line.groupby("angle_deg")[["error", "likelihood"]].mean()
            style = {"color": sampler_colour(str(sampler)), "label": f"{sampler} ({line['n_pixels'].iloc[0]} px)"}
            panels[0, column].plot(curve.index, curve["error"].to_numpy(), **style)
            panels[1, column].plot(curve.index, curve["likelihood"].to_numpy(), **style)
        panels[0, column].set(title=f"{source}: rotation about {axis}", ylabel="error e_ave (Eq. 2)")
        panels[1, column].set(xlabel="rotation (degrees)", ylabel="likelihood exp(-e/σ_e) (Eq. 3)", yscale="log")
    figure.legend(*panels[0, 0].get_legend_handles_labels(), loc="outside right upper", fontsize=8)
    return figure


def start_and_end(by_replicate: pd.DataFrame) -> Figure:
    """Per dataset a panel: each replicate's mean error after the first iteration (x) against its
    mean final error (y), the diagonal and the 10% line. ``by_replicate``:
    ``replicates.convergence_by_replicate``."""
    datasets = list(dict.fromkeys(by_replicate["dataset"].astype(str)))
    figure = Figure(figsize=(4.2 * len(datasets), 4.0), layout="constrained")
    for ax, dataset in zip(np.atleast_1d(figure.subplots(1, len(datasets))), datasets):
        rows = by_replicate[by_replicate["dataset"].astype(str) == dataset]
        top = float(max(rows["start_error_pct"].max(), rows["final_error_pct"].max())) * 1.05
        ax.plot([0, top], [0, top], color="0.6", linewidth=0.8)
        ax.axhline(10.0, color="C3", linewidth=0.8, linestyle=":")
        ax.scatter(rows["start_error_pct"], rows["final_error_pct"], s=18)
        ax.set(title=dataset, xlabel="error after iteration 1 (%)", ylabel="final error (%)", xlim=(0, top), ylim=(0, top))
    return figure
