"""The ``nerfloc`` command: every subcommand's flags described, settings flags made from the
models' fields, and ``--help`` answered at once (no torch, Ray, MLflow or pandas imported)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nerfloc_core.cli import flags, parsers
from nerfloc_core.localise import TrialConfig
from nerfloc_core.train import TrainConfig
from orchestrator.cli import COMMANDS, command_flags

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "ray", "mlflow", "pandas")
LOADED = """import sys
from orchestrator.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(" ".join(name for name in {heavy} if name in sys.modules))
"""


def test_the_schemas_are_the_models():
    """schemas.json is what ``python -m nerfloc_core.cli.flags`` writes from the models: rerun it when they change."""
    assert json.loads(flags.SCHEMAS.read_text()) == {"TrialConfig": TrialConfig.model_json_schema(),
                                                     "TrainConfig": TrainConfig.model_json_schema()}


@pytest.mark.parametrize("model", [TrialConfig, TrainConfig])
def test_every_setting_is_described(model):
    assert [name for name, field in model.model_fields.items() if not field.description] == []


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_flag_has_a_help_text(name):
    actions = [a for a in command_flags(name)._actions if not isinstance(a, argparse._HelpAction)]
    shown = {a.dest for a in actions if a.help != argparse.SUPPRESS}
    assert [a.option_strings or a.dest for a in actions if not a.help] == []
    hidden = [a.option_strings for a in actions if a.help == argparse.SUPPRESS and a.dest not in shown]
    assert hidden == []  # only aliases of a shown flag are hidden


def test_the_trial_flags_are_the_config_names_and_the_old_spellings_still_work():
    parser = parsers.localise()
    given = parser.parse_args(["--dataset", "lego", "--n-poses", "30", "--pixels", "50", "--pts", "8",
                               "--mode", "patch", "--replicate", "3", "--keep-fraction", "0.5"])
    config = TrialConfig(**flags.settings(given, "TrialConfig"))
    assert config == TrialConfig(dataset="lego", n_poses=30, n_pixels=50, n_pts=8, mode="patch", replicate=3,
                                 keep_fraction=0.5)
    assert TrialConfig(**flags.settings(parser.parse_args(["--dataset", "lego"]), "TrialConfig")) == \
        TrialConfig(dataset="lego")
    assert "--poses" not in parser.format_help() and "--n-poses" in parser.format_help()
    tracked = flags.settings(parsers.track().parse_args(["--dataset", "lego", "--poses", "9"]), "TrialConfig")
    assert tracked["n_poses"] == 9 and "replicate" not in tracked  # a sequence sets its frames' replicates


def test_the_procedural_field_is_named_procedural_and_its_former_name_exact_still_works():
    for command in (parsers.localise, parsers.track, parsers.likelihood_study):
        for name in ("procedural", "exact"):
            assert command().parse_args(["--dataset", "procedural", "--field", name]).field == "procedural"


def test_the_help_shows_the_defaults():
    text = " ".join(parsers.localise().format_help().split())
    assert "(default: 45)" in text and "(default: MSERrand)" in text and "(default: 0)" in text


def run_cli(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", LOADED.format(heavy=HEAVY), *argv], cwd=REPO, capture_output=True,
                          text=True, timeout=60)


@pytest.mark.parametrize("command", ["launch", "localise"])
def test_help_answers_within_a_second_without_the_heavy_imports(command):
    best = float("inf")
    for _ in range(3):  # the quickest of three: a busy machine slows a start
        start = time.perf_counter()
        out = run_cli(command, "--help")
        best = min(best, time.perf_counter() - start)
    assert out.returncode == 0 and "usage: nerfloc " + command in out.stdout
    assert out.stdout.splitlines()[-1] == "", f"--help imported {out.stdout.splitlines()[-1]}"
    assert best < 1.0, f"nerfloc {command} --help took {best:.2f} s"


def test_the_top_level_help_and_a_bad_flag_need_no_heavy_import():
    listed = run_cli("--help")
    assert all(name in listed.stdout for name in COMMANDS) and listed.stdout.splitlines()[-1] == ""
    bad = run_cli("train", "--dataset", "lego", "--out", "x", "--no-such-flag")
    assert "unrecognized arguments: --no-such-flag" in bad.stderr and bad.stdout.strip() == ""


@pytest.mark.slow
@pytest.mark.parametrize("module, command", [
    ("orchestrator.launch", "launch"), ("orchestrator.aggregate", "aggregate"),
    ("orchestrator.sensitivity", "sensitivity"), ("orchestrator.snapshot", "snapshot"),
    ("orchestrator.sync_mlflow", "sync-mlflow"), ("nerfloc_core.train", "train"), ("nerfloc_core.render", "render"),
    ("nerfloc_core.localise", "localise"), ("nerfloc_core.likelihood_study", "likelihood-study"),
    ("nerfloc_core.track", "track")])
def test_python_m_runs_the_same_command(module, command):
    out = subprocess.run([sys.executable, "-m", module, "--help"], cwd=REPO, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and out.stdout == command_flags(command).format_help()
