"""What a launch says while it runs: never 30 s without a line (with --no-progress), all of it
kept in the results' launch.log; with -q only warnings and errors, each worker warning once."""

from __future__ import annotations

import os
import subprocess
import threading
import time

import pytest
from orchestrator_support import REPO, SMALL_SCENE, command, run, small_grid, stop_group

GAP_SECONDS = 30.0


@pytest.mark.slow  # a real launch: Ray, trials rendering their views into a fresh cache, aggregate
def test_a_launch_without_progress_bars_is_never_silent_for_30_s_and_keeps_a_log(tmp_path):
    results = tmp_path / "results"
    scene = {**SMALL_SCENE, "options": {**SMALL_SCENE["options"], "resolution": 48, "n_test": 6}}
    grid = small_grid(tmp_path, str(results), models=str(tmp_path / "models"), datasets=[scene],
                      samplers=["rand", "MSER"], modes=["pixel"], n_poses=[10], seeds=[0])
    process = subprocess.Popen(command("orchestrator.launch", str(grid), "--no-progress", "--workers", "1"), cwd=REPO,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                               env=os.environ.copy())
    stamped = []  # (seconds since start, line)
    started = time.monotonic()

    def read():
        for line in process.stdout:
            stamped.append((time.monotonic() - started, line.rstrip("\n")))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        process.wait(540)
    finally:
        stop_group(process)
        reader.join(10)
    ended = time.monotonic() - started
    output = "\n".join(line for _, line in stamped)
    assert process.returncode == 0, output
    times = [0.0] + [t for t, _ in stamped] + [ended]
    gaps = [(b - a, line) for a, b, (_, line) in zip(times, times[1:], stamped + [(ended, "<exit>")])]
    worst = max(gaps)
    assert worst[0] < GAP_SECONDS, f"{worst[0]:.0f} s without a line before {worst[1]!r}:\n{output}"
    assert "MLflow runs table" in output and "rendered into the cache" not in output  # views rendered by the trials
    assert list((tmp_path / "models").glob("procedural-views-*/test-*.pt"))
    log = (results / "launch.log").read_text()
    assert "--- launch at" in log and "MLflow runs table" in log and "done in" in log and "report, tables" in log


@pytest.mark.slow  # a real launch: Ray, two workers, MLflow, aggregate
def test_a_quiet_launch_says_only_warnings_and_each_worker_warning_once(tmp_path):
    """-q reaches the aggregate step, Ray and MLflow; the native kernel's fallback warning, raised in
    every worker process (no C compiler here), is said once, by the driver."""
    from nerfloc_core.fields.grid import GridField
    from nerfloc_core.fields.io import save_field

    save_field(GridField([-1.5] * 3, [1.5] * 3, [8] * 3, n_features=4, hidden=8), tmp_path / "field.pt")
    results = tmp_path / "results"
    grid = small_grid(tmp_path, str(results), models=str(tmp_path / "models"), samplers=["rand", "MSER"],
                      modes=["pixel"], n_poses=[10], seeds=[0, 1], resources={"num_cpus": 1, "trials_per_call": 1},
                      field={"type": "checkpoint", "checkpoint": str(tmp_path / "field.pt")})
    out = run("orchestrator.launch", str(grid), "-q", "--workers", "2", env={"CC": "no-such-compiler"}, timeout=500)
    assert out.returncode == 0, out.stdout + out.stderr
    assert (results / "report" / "index.html").is_file()  # the aggregate step ran, quietly
    assert out.stdout == "", out.stdout
    lines = out.stderr.splitlines()
    assert all(line.startswith("warning: ") for line in lines), out.stderr
    fallback = [line for line in lines if "native kernel grid_render: no C compiler (no-such-compiler)" in line]
    assert len(fallback) == 1 and "said once" in fallback[0], out.stderr
    assert "TrialWorker pid=" not in out.stderr  # not also Ray's copy of a worker's output
