"""A synthetic results location with known values, written through orchestrator.storage."""

from __future__ import annotations

import itertools
import json
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from orchestrator.storage import ResultStore

SAMPLERS = ["ORB", "ORBrand", "randfix", "rand", "MSER", "MSERrand"]
GRID_AXES = {"n_poses": [5, 45], "n_pixels": [100, 500], "n_pts": [16, 64], "seed": [0, 1, 2]}
ITERATIONS = 5
START = datetime(2026, 1, 1, tzinfo=timezone.utc)


def trial_rows(datasets=("lego", "drums", "procedural"), samplers=SAMPLERS, modes=("pixel", "patch"), seed=0):
    """One ok row per trial of a small grid; errors drawn so samplers differ (MSERrand best)."""
    rng = np.random.default_rng(seed)
    rows = []
    axes = itertools.product(datasets, samplers, modes, *GRID_AXES.values())
    for n, (dataset, sampler, mode, n_poses, n_pixels, n_pts, s) in enumerate(axes):
        error = (60 - 8 * samplers.index(sampler)) * rng.uniform(0.5, 1.5)
        fp = n_poses * n_pixels * n_pts * ITERATIONS
        rows.append({
            "trial_id": f"t{n:05d}", "dataset": dataset, "sampler": sampler, "mode": mode,
            "n_poses": n_poses, "n_pixels": n_pixels, "n_pts": n_pts, "seed": s, "query_view": s,
            "iterations": ITERATIONS, "sigma_e": 2.0, "error_pct": error,
            "translation_error_pct": error * rng.uniform(0.3, 0.9), "rotation_error_pct": error * rng.uniform(0.2, 1.0),
            "rotation_error_deg": error * 1.8, "forward_passes": fp,
            "forward_passes_to_10pct": int(fp * rng.uniform(0.2, 1.0)) if error < 25 else None,
            "n_pixels_rendered": n_poses * n_pixels * ITERATIONS, "wall_seconds": float(rng.uniform(1, 3)),
            "field": "exact", "status": "ok", "error_message": None, "attempts": 1,
            "params_json": json.dumps({"dataset": dataset}), "launch_id": "L1", "attempt_id": f"a{n:05d}",
            "worker": "w0", "finished_at": START + timedelta(seconds=n),
        })  # fmt: skip
    return rows


def iteration_rows(trial: dict) -> list[dict]:
    """Error falling geometrically to the trial's final error; forward passes per iteration fixed."""
    per_iteration = trial["forward_passes"] // ITERATIONS
    return [{
        "trial_id": trial["trial_id"], "iteration": i,
        "error_pct": trial["error_pct"] * 2 ** (ITERATIONS - 1 - i),
        "translation_error_pct": trial["translation_error_pct"], "rotation_error_pct": trial["rotation_error_pct"],
        "rotation_error_deg": trial["rotation_error_deg"], "best_weight": 0.5,
        "cumulative_forward_passes": per_iteration * (i + 1), "attempt_id": trial["attempt_id"],
    } for i in range(ITERATIONS)]  # fmt: skip


def failed_row(trial: dict, message: str, seconds: int) -> dict:
    return {**trial, "status": "failed", "error_message": message, "error_pct": 99.0,
            "attempt_id": trial["attempt_id"] + f"-f{seconds}", "finished_at": START + timedelta(days=1, seconds=seconds)}  # fmt: skip


def write_results(location: Path, rows: list[dict], failed: list[dict] = (), grid_yaml: str | None = None) -> None:
    """Write ok rows (with iterations) in two part files, then failed attempts in a third."""
    store = ResultStore(location)
    store.makedirs()
    half = len(rows) // 2
    for part in (rows[:half], rows[half:]):
        store.write(part, [it for row in part for it in iteration_rows(row)])
    if failed:
        store.write(list(failed), [])
    if grid_yaml is not None:
        (Path(location) / "grid.yaml").write_text(grid_yaml)
