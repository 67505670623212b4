"""The paper's tables and figures from a results location, beside the paper's published figures.

    python -m orchestrator.aggregate RESULTS --out DIR [--te-re-pixels 100 --te-re-poses 45]

writes under DIR: ``tables/<name>.{md,tex,csv}``, ``figures/<name>.{png,svg}``, ``report.md``
(every table) and ``index.html`` (the dashboard, one self-contained page). It reads whatever
trials have finished, so it can be rerun while a grid is still running.
"""

from __future__ import annotations

import io
import tempfile
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from functools import cached_property
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from dashboards.page import render_page
from nerfloc_core.files import replace_path
from nerfloc_core.logs import log as logger, setup
from orchestrator.cli import aggregate_parser
from orchestrator.grid import Grid, GridError, expand, parse_yaml
from orchestrator.report import compare, figures, paper_tables, replicate_tables, sequences
from orchestrator.report.order import PAPER_ORDER, by_resampler, ordered
from orchestrator.report.results import NotResults, Results, read_results
from orchestrator.report.table import Table
from orchestrator.tracking import git_commit


@dataclass
class ReportFigure:
    name: str  # file stem
    title: str
    caption: str
    figure: Figure

    @cached_property
    def png(self) -> bytes:
        buffer = io.BytesIO()
        self.figure.savefig(buffer, format="png", dpi=110)
        return buffer.getvalue()

    def write(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        (directory / f"{self.name}.png").write_bytes(self.png)
        self.figure.savefig(directory / f"{self.name}.svg", format="svg")


@dataclass
class Report:
    metadata: dict[str, str]
    notes: list[str]  # what is missing or failed
    grid_text: str | None = None  # the launched grid file
    sections: list[tuple[str, list[Table | ReportFigure]]] = field(default_factory=list)

    @property
    def tables(self) -> list[Table]:
        return [item for _, items in self.sections for item in items if isinstance(item, Table)]

    @property
    def figures(self) -> list[ReportFigure]:
        return [item for _, items in self.sections for item in items if isinstance(item, ReportFigure)]


def build_report(results: Results, n_pixels: int = 100, n_poses: int = 45) -> Report:
    planned = planned_trials(results)
    results = of_the_grid(results, planned)
    metadata = run_metadata(results, planned)
    progress = [] if planned is None else [progress_table(results, planned)]
    tracking = sequences.tracking_tables(by_resampler(results.trials), results.frames)
    results = replace(results, trials=results.trials[~sequences.tracked(results.trials)].reset_index(drop=True))
    notes = coverage_notes(results, n_pixels, n_poses) if not results.trials.empty or not tracking else \
        base_notes(results) + failed_note(results)
    report = Report(metadata, notes, results.grid_text)
    results = replace(results, trials=by_resampler(results.trials))  # rows per resampler where there are several
    trials = results.trials
    ours = {} if trials.empty else {
        "mean_error": paper_tables.mean_error_table(trials),
        "te_re": paper_tables.te_re_table(trials, n_pixels, n_poses),
        "forward_passes": paper_tables.forward_pass_table(trials),
    }  # fmt: skip
    plots = (trial_figures(results) if ours else []) + likelihood_figures(results)
    sections = [
        ("Progress", progress),
        ("The paper's tables", [t for t in ours.values() if not t.data.empty]),  # the notes say why not
        ("Tracking", tracking),
        ("Figures", plots),
        ("Comparison with the paper", comparison_tables(ours, trials, n_pixels, n_poses) if ours else []),
        ("Statistics over replicates", replicate_items(results) if ours else []),
        ("Failed trials", [failed_table(results.failed)] if not results.failed.empty else []),
    ]
    report.sections = [(title, items) for title, items in sections if items]
    if ours and not report_has(report, "compare_mean_error"):
        report.notes.append("None of our datasets is in the paper's tables (lego, drums, chair, fern, flower): "
                            "no comparison with the paper.")
    return report


def report_has(report: Report, table_name: str) -> bool:
    return any(table.name == table_name for table in report.tables)


def comparison_tables(ours: dict[str, Table], trials: pd.DataFrame, n_pixels: int, n_poses: int) -> list[Table]:
    """Ours beside the paper's published tables, for the datasets both have (none where none)."""
    data = {"mean_error": ours["mean_error"].data, "te": ours["te_re"].data, "re": ours["te_re"].data,
            "forward_passes": ours["forward_passes"].data}  # fmt: skip
    settings = {
        "mean_error": "Ours aggregated over the settings present; the paper's over its full grid.",
        "te": f"Ours at N_pixels = {n_pixels}, N_poses = {n_poses}; the paper's at 100 and 45.",
        "forward_passes": "Fewest forward passes of any trial to ≤ 10% error.",
    }
    settings["re"] = settings["te"]
    tables = [compare.comparison_table(data[q.name], q, settings[q.name]) for q in compare.QUANTITIES]
    agreement = compare.rank_agreement(data)
    tables = [t for t in tables if t is not None] + ([agreement] if agreement is not None else [])
    if tables:
        tables.append(replicate_tables.rank_agreement_table(trials, compare.reference("mean_error")))
    return [t for t in tables if not t.data.empty]


def replicate_items(results: Results) -> list[Table | ReportFigure]:
    """Replicate-level tests, the per-replicate table, the variance split and convergence by start
    (pairs need two samplers)."""
    trials = results.trials
    tables = []
    if trials["sampler"].nunique() > 1:
        tables.append(replicate_tables.sampler_pairs_table(trials))
        if "MSERrand" in set(trials["sampler"]):
            tables.append(replicate_tables.against_best_table(trials))
    tables += [replicate_tables.per_replicate_table(trials), replicate_tables.variance_table(trials)]
    if results.iterations.empty:
        return [t for t in tables if not t.data.empty]
    convergence = replicate_tables.convergence_table(trials, results.iterations)
    return [t for t in tables if not t.data.empty] + [convergence, ReportFigure(
        "start_and_end", "Start and end of each replicate",
        "Each replicate's mean error after the first iteration against its mean final error, over its matched "
        "trials of every sampler and mode; grey: no change, red: 10%.",
        figures.start_and_end(convergence.data))]


def trial_figures(results: Results) -> list[ReportFigure]:
    items = [
        ReportFigure(f"heatmap_{n_pts}pt", f"Final error, {n_pts} points per ray",
                     "Mean final pose error (%) over seeds per sampler and mode (rows) against "
                     "N_poses / N_pixels (columns); one colour scale for every heatmap.", figure)
        for n_pts, figure in figures.heatmaps(results.trials).items()
    ]  # fmt: skip
    if not results.iterations.empty:
        items.append(ReportFigure(
            "convergence", "Convergence",
            "Mean pose error over trials at each iteration, against the iteration (top) and against "
            "the mean cumulative forward passes spent by then (bottom). Solid: pixel, dashed: patch.",
            figures.convergence(results.trials, results.iterations),
        ))  # fmt: skip
    return items


def likelihood_figures(results: Results) -> list[ReportFigure]:
    if results.likelihood.empty:
        return []
    return [ReportFigure(
        "likelihood", "Likelihood against rotation",
        "The error (Eq. 2) and likelihood (Eq. 3) of each sampler's pixels as the pose is turned away "
        "from a test view's (the paper's likelihood figure; `python -m nerfloc_core.likelihood_study "
        "--out RESULTS/likelihood`).",
        figures.likelihood_curves(results.likelihood),
    )]  # fmt: skip


def failed_table(failed: pd.DataFrame) -> Table:
    columns = ["trial_id", "dataset", "sampler", "mode", "n_poses", "n_pixels", "n_pts", "seed", "error_message"]
    data = failed[columns]
    display = data.astype(str).assign(error_message=data["error_message"].astype(str).str.slice(0, 200))
    return Table(
        name="failed_trials",
        title="Failed trials",
        caption="Trials whose every attempt failed; they are not counted in any table or figure.",
        data=data,
        display=display.set_index("trial_id"),
    )


def run_metadata(results: Results, planned: pd.DataFrame | None) -> dict[str, str]:
    trials = results.trials
    finished = pd.to_datetime(pd.concat([trials["finished_at"], results.failed["finished_at"]]))
    return {
        "results": results.location,
        "grid": grid_name(results),
        "git commit (aggregating code)": git_commit(),
        "trials done": str(len(trials)) + ("" if planned is None else f" of {len(planned)}"),
        "trials failed": str(len(results.failed)),
        "launches": launches(pd.concat([trials, results.failed])),
        "total forward passes": f"{int(trials['forward_passes'].sum()):,}",
        "trial compute time": f"{trials['wall_seconds'].sum():.1f} s",
        "wall time (first to last finished trial)": f"{(finished.max() - finished.min()).total_seconds():.1f} s"
        if len(finished) else "–",
        "generated": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }  # fmt: skip


def launches(attempts: pd.DataFrame) -> str:
    """How many launches wrote these trials, and the latest one's id."""
    if attempts.empty:
        return "–"
    latest = attempts.sort_values("finished_at")["launch_id"].iloc[-1]
    return f"{attempts['launch_id'].nunique()} (latest {latest})"


def launched_grid(results: Results) -> dict | None:
    """The launched grid (grid.yaml) as plain data, read within the grid loader's limits (an alias
    bomb is refused); None where there is none or it is not a readable mapping."""
    if results.grid_text is None:
        return None
    try:
        grid = parse_yaml(results.grid_text, "grid.yaml: ")
    except GridError:
        return None
    return grid if isinstance(grid, dict) else None


def grid_name(results: Results) -> str:
    grid = launched_grid(results)
    if grid is None:
        return "no readable grid.yaml in the results"
    return str(grid.get("name", "unnamed")) + " (grid.yaml)"


def planned_trials(results: Results) -> pd.DataFrame | None:
    """The launched grid's trials (trial_id and settings), if its grid.yaml is readable."""
    grid = launched_grid(results)
    if grid is None:
        return None
    try:
        trials = expand(Grid.model_validate(grid))
    except ValueError:  # a grid this version refuses, or with a trial it refuses (InvalidTrial)
        return None
    return pd.DataFrame([{"trial_id": t.trial_id, **t.params} for t in trials])


def of_the_grid(results: Results, planned: pd.DataFrame | None) -> Results:
    """Only the trials of the launched grid (grid.yaml), where it is readable: a location relaunched
    with other settings also holds trials of the earlier ones, which must not share a cell with
    these; how many were left out goes to the warnings."""
    if planned is None:
        return results
    wanted = set(planned["trial_id"])
    kept = {name: frame[frame["trial_id"].isin(wanted)].reset_index(drop=True)
            for name, frame in (("trials", results.trials), ("failed", results.failed), ("iterations", results.iterations),
                                ("frames", results.frames)) if "trial_id" in frame}
    dropped = len(results.trials) - len(kept["trials"]) + len(results.failed) - len(kept["failed"])
    if not dropped:
        return results
    note = (f"{dropped} trial(s) of other settings left out (launched into this location with another grid than "
            "its grid.yaml, the latest launch's): the report holds the trials of grid.yaml only")
    return replace(results, **kept, warnings=results.warnings + [note])


def progress_table(results: Results, planned: pd.DataFrame) -> Table:
    """Per dataset: the grid's trials done, failed and still to run."""
    state = pd.Series("to run", index=planned["trial_id"])
    state[state.index.isin(results.trials["trial_id"])] = "done"
    state[state.index.isin(results.failed["trial_id"])] = "failed"
    counts = pd.crosstab(ordered(planned)["dataset"], state.to_numpy(), margins=True, margins_name="all")
    counts = counts.reindex(columns=["done", "failed", "to run", "all"], fill_value=0)
    return Table(
        name="progress",
        title="Progress of the grid",
        caption="Trials of the launched grid (grid.yaml) per dataset: done (ok), failed (every attempt), still to run.",
        data=counts.reset_index(),
        display=counts.astype(str).rename_axis(index="dataset", columns=None),
    )


def base_notes(results: Results) -> list[str]:
    """The part files skipped and what else was left out."""
    return [f"Unreadable part file skipped (the next launch sets it aside in quarantine/ and reruns its trials): "
            f"{path}: {why}" for path, why in sorted(results.unreadable.items())] + results.warnings


def failed_note(results: Results) -> list[str]:
    return [f"Failed trials, not counted: {len(results.failed)} (see 'Failed trials')."] if len(results.failed) else []


def coverage_notes(results: Results, n_pixels: int, n_poses: int) -> list[str]:
    """What the results lack against the paper's datasets, samplers and modes, and what failed."""
    trials = results.trials
    notes = base_notes(results)
    if trials.empty:
        return notes + ["No trial has finished yet: no tables or figures."]
    for column, known in PAPER_ORDER.items():
        absent = [value for value in known if value not in set(trials[column])]
        if absent:
            notes.append(f"No results for the paper's {column}s: {', '.join(absent)}.")
    chosen = trials[(trials["n_pixels"] == n_pixels) & (trials["n_poses"] == n_poses)]
    if chosen.empty:
        present = sorted(set(zip(trials["n_pixels"], trials["n_poses"])))
        notes.append(f"No trials with N_pixels = {n_pixels} and N_poses = {n_poses} for the TE/RE table; "
                     f"(N_pixels, N_poses) present: {', '.join(map(str, present))}.")  # fmt: skip
    notes += failed_note(results)
    if results.likelihood.empty:
        notes.append("No likelihood-study results (likelihood/*.csv).")
    return notes


REPORT_ENTRIES = ("tables", "figures", "report.md", "index.html")  # what write_report puts in its folder


def write_report(report: Report, out: Path) -> None:
    """Write the report into a folder beside ``out``, then move each of its entries into ``out``
    in place of the previous report's: a failure on the way leaves the previous report as it was,
    never half a report (other files in ``out`` are left alone)."""
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{out.name}.partial-", dir=out.parent) as staging:
        write_files(report, Path(staging))
        for name in REPORT_ENTRIES:
            replace_path(Path(staging) / name, out / name)


def write_files(report: Report, out: Path) -> None:
    (out / "tables").mkdir()
    (out / "figures").mkdir()
    for table in report.tables:
        table.write(out / "tables")
    for item in report.figures:
        item.write(out / "figures")
    (out / "report.md").write_text(render_markdown(report))
    (out / "index.html").write_text(render_page(report))


def render_markdown(report: Report) -> str:
    lines = ["# nerfloc results", ""] + [f"- {key}: {value}" for key, value in report.metadata.items()]
    lines += [""] + [f"- {note}" for note in report.notes]
    for title, items in report.sections:
        lines += ["", f"## {title}", ""]
        lines += [item.to_markdown() if isinstance(item, Table) else f"![{item.title}](figures/{item.name}.png)"
                  for item in items]  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    args = aggregate_parser().parse_args(argv)
    setup(args)
    try:
        results = read_results(args.results)
    except NotResults as error:
        raise SystemExit(f"error: {error}") from error
    report = build_report(results, args.te_re_pixels, args.te_re_poses)
    try:
        write_report(report, args.out)
    except OSError as error:
        raise SystemExit(f"error: cannot write the report to {args.out}: {error}") from error
    logger.info(f"wrote {len(report.tables)} tables, {len(report.figures)} figures and {args.out / 'index.html'}")
    for note in report.notes:
        logger.info(f"note: {note}")


if __name__ == "__main__":
    main()
