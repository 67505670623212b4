"""The dashboard page in real headless Chromium: it loads without console messages, its tables
hold the expected numbers, and its screenshot is not blank.

`check_dashboard(results, out)` runs on any results location: the synthetic one here, and the
real results of a quickstart-axes launch in tests/test_launch.py.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import pandas as pd
import pytest
from matplotlib import image
from synthetic_results import failed_row, trial_rows, write_results

from orchestrator.aggregate import main

CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--enable-logging=stderr", "--v=0", "--hide-scrollbars", "--window-size=1400,3000",
]  # fmt: skip
KEYS = ["mode", "sampler", "dataset"]
pytestmark = pytest.mark.slow  # a real browser; the plain `python -m pytest` (CI) runs these


def chromium(page: Path, *args: str, timeout: float = 60) -> tuple[str, str]:
    """(stdout, console messages) of headless Chromium on `page`; its process group is killed after."""
    if shutil.which("chromium") is None:
        pytest.fail("chromium not installed: run `bash scripts/system-packages.sh` (the README's test command does)")
    with tempfile.TemporaryDirectory() as profile:
        process = subprocess.Popen(
            ["chromium", *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args, page.resolve().as_uri()],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        )  # fmt: skip
        try:
            stdout, stderr = process.communicate(timeout=timeout)
        finally:
            try:
                os.killpg(process.pid, signal.SIGKILL)  # the browser's helper processes too
            except ProcessLookupError:
                pass
            process.wait()
    return stdout, "\n".join(re.findall(r":CONSOLE[^\]]*\] (.*)", stderr))


class Tables(HTMLParser):
    """Text of every cell of every <table> with an id: {id: [[cell, ...], ...]}."""

    def __init__(self):
        super().__init__()
        self.tables, self._table, self._cell = {}, None, None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "table" and "id" in attrs:
            self._table = self.tables.setdefault(attrs["id"], [])
        elif tag == "tr" and self._table is not None:
            self._table.append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = []

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._table[-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = None


def dom_tables(html: str) -> dict[str, list[list[str]]]:
    parser = Tables()
    parser.feed(html)
    return parser.tables


def body_row(table: list[list[str]], mode: str, sampler: str) -> list[str]:
    """The data cells of a (mode, sampler) row; the mode cell spans rows, so it opens only the first."""
    current = None
    for row in table:
        if len(row) >= 2 and row[0] in ("patch", "pixel"):
            current, row = row[0], row[1:]
        if current == mode and row and row[0] == sampler:
            return row[1:]
    raise KeyError((mode, sampler))


def raw_ok_trials(results: Path) -> pd.DataFrame:
    """The last ok row per trial, read straight from the Parquet parts (independent of the reader)."""
    frame = pd.concat([pd.read_parquet(p) for p in sorted((results / "trials").glob("*.parquet"))])
    ok = frame[frame["status"] == "ok"].sort_values("finished_at", kind="stable")
    return ok.drop_duplicates("trial_id", keep="last")


def check_dashboard(results: Path, out: Path) -> dict:
    """Aggregate `results` into `out`, load the page in Chromium and check it; returns its tables."""
    main([str(results), "--out", str(out)])
    page = out / "index.html"
    dom, console = chromium(page, "--dump-dom", f"--screenshot={out / 'screenshot.png'}")
    assert console == "", f"console messages: {console}"
    links = re.findall(r'(?:src|href)="([^"]*)"', page.read_text())
    assert links and all(link.startswith(("data:", "#")) for link in links), "the page must be self-contained"
    tables = dom_tables(dom)

    trials = raw_ok_trials(results)
    metadata = dict(tables["metadata"])
    assert metadata["trials done"].split()[0] == str(len(trials))
    assert metadata["total forward passes"] == f"{int(trials['forward_passes'].sum()):,}"

    mean_error = tables["T_mean_error"]
    datasets = mean_error[0][2:]
    for (mode, sampler), group in trials.groupby(["mode", "sampler"]):
        cells = dict(zip(datasets, body_row(mean_error, mode, sampler)))
        for dataset, errors in group.groupby("dataset")["error_pct"]:
            assert cells[dataset].split(" ")[0] == f"{errors.mean():.2f}"  # "mean [low, high] n=..."

    shot = image.imread(out / "screenshot.png")
    assert shot.shape[0] > 1000 and shot[..., :3].std() > 0.05, "blank screenshot"
    rows_per_band = shot[..., :3].std(axis=(1, 2)) > 0.01
    assert rows_per_band.mean() > 0.3, "page mostly empty"
    return tables


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    root = tmp_path_factory.mktemp("dashboard")
    rows = trial_rows(datasets=("lego", "procedural"))
    write_results(root / "results", rows, [failed_row({**rows[0], "trial_id": "bad"}, "worker <died> & gone", 0)])
    return root / "results", root / "out"


def test_dashboard_in_chromium(synthetic):
    results, out = synthetic
    tables = check_dashboard(results, out)
    trials = raw_ok_trials(results)

    assert dict(tables["metadata"])["launches"] == "1 (latest L1)"
    forward = tables["T_forward_passes"]
    assert body_row(forward, "pixel", "ORB") == ["–", "–"]  # no ORB trial is below 10%
    compare = tables["T_compare_mean_error"]
    paper = pd.read_csv(Path(__file__).parents[1] / "orchestrator/reference/paper_table_mean_error.csv")
    paper = paper.set_index(KEYS)["mean_error_pct"]
    row = body_row(compare, "patch", "MSERrand")  # lego ours, paper, difference: the only dataset both have
    ours = trials[(trials["mode"] == "patch") & (trials["sampler"] == "MSERrand") & (trials["dataset"] == "lego")]
    assert len(row) == 3 and [cell.split(" ± ")[0] for cell in row[:2]] == [
        f"{ours['error_pct'].mean():.2f}", f"{paper['patch', 'MSERrand', 'lego']:.2f}"]
    failed = tables["T_failed_trials"]
    assert failed[-1][0] == "bad" and failed[-1][-1] == "worker <died> & gone"  # escaped, shown as text
    notes = (out / "index.html").read_text()
    assert "No results for the paper&#x27;s datasets: drums, chair, fern, flower." in notes
    assert "<script" not in notes


def test_console_check_catches_errors(tmp_path):
    """The console check can fail: a page with script errors is caught."""
    page = tmp_path / "bad.html"
    page.write_text('<!doctype html><link rel="icon" href="data:,"><script>console.error("broken"); notDefined();</script>')
    _, console = chromium(page, "--dump-dom")
    assert '"broken"' in console and "notDefined is not defined" in console


WIDTH_PROBE = """<script>window.onload = function () {
  var wide = [];
  document.querySelectorAll("div.table").forEach(function (item) {
    var right = item.querySelector("table").getBoundingClientRect().right;
    if (right > document.documentElement.clientWidth) wide.push(item.id + ":" + Math.round(right));
  });
  var out = document.createElement("pre"); out.id = "wide"; out.textContent = "WIDE[" + wide.join(",") + "]";
  document.body.appendChild(out);
};</script>"""


def test_every_table_fits_a_1280_pixel_page_with_all_five_of_the_papers_datasets(tmp_path):
    write_results(tmp_path / "results", trial_rows(datasets=("lego", "drums", "chair", "fern", "flower")))
    main([str(tmp_path / "results"), "--out", str(tmp_path / "out")])
    probe = tmp_path / "out" / "probe.html"  # the page with a script that lists tables wider than the window
    probe.write_text((tmp_path / "out" / "index.html").read_text().replace("</body>", WIDTH_PROBE + "</body>"))
    dom, _ = chromium(probe, "--window-size=1280,2000", "--virtual-time-budget=5000", "--dump-dom")
    found = re.search(r'<pre id="wide">WIDE\[([^\]]*)\]', dom)
    assert found is not None, "the width probe did not run"
    assert found.group(1) == "", f"tables wider than 1280 px: {found.group(1)}"
