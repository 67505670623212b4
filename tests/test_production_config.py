"""The production configuration: a short trial with NERFLOC_COMPILE and NERFLOC_NATIVE at their
defaults (unset), in a fresh process, gives the result the suite's configuration gives (the suite
forces eager kernels, tests/conftest.py), and says which render path it took."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from nerfloc_core.render import native
from nerfloc_core.render.backend import render_backend
from nerfloc_core.render.compiling import COMPILE_ENV, compile_policy
from nerfloc_core.datasets import procedural
from nerfloc_core.localise import TrialConfig, run_trial
from tests.test_occupancy import baked_field

SWITCHES = (COMPILE_ENV, native.NATIVE_ENV)
REPO = Path(__file__).resolve().parents[1]  # (not conftest's: importing it sets the suite's switches)


def short_trial() -> dict:
    """A short trial on a procedural scene baked into a grid field, on one thread as trials run:
    its final errors, the render path the field took here (native or torch) and the switches read."""
    torch.set_num_threads(1)
    dataset = procedural.load_procedural(resolution=48, n_test=3, splits=("test",))
    field = baked_field(dataset)
    config = TrialConfig(dataset=dataset.name, sampler="MSERrand", mode="pixel", n_poses=12, n_pixels=90, n_pts=16,
                         iterations=6, seed=1)
    with torch.no_grad():
        result = run_trial(config, field, dataset)
    return {"error_pct": result.error_pct, "rotation_error_deg": result.rotation_error_deg,
            "path": render_backend(field, "cpu").name, "compile": compile_policy(), "native": native.setting()}


def default_process_trial() -> dict:
    """:func:`short_trial` in a new process with the switches removed from its environment."""
    env = {key: value for key, value in os.environ.items() if key not in SWITCHES}
    code = "import json; from tests.test_production_config import short_trial; print(json.dumps(short_trial()))"
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_trial_under_the_default_switches_matches_the_suites_configuration(record_property):
    production, suite = default_process_trial(), short_trial()
    record_property("production_render_path", production["path"])
    print(f"render path under the default switches: {production['path']} (the suite's: {suite['path']})")
    assert production["compile"] == "auto" and production["native"] == "auto"  # the defaults, not the suite's
    assert production["path"] in ("native", "torch")
    if production["path"] == suite["path"]:  # the same kernels: a short trial never reaches the compiled ones
        assert production["error_pct"] == suite["error_pct"], production
        assert production["rotation_error_deg"] == suite["rotation_error_deg"], production
    else:
        assert production["error_pct"] == pytest.approx(suite["error_pct"], abs=1e-6), production
