"""The commands' output goes through ``logging`` (the ``nerfloc`` logger and the modules' own), with -v and -q."""

import argparse
import os

import pytest

from nerfloc_core.logs import add_flags, level_flags, log, setup


@pytest.fixture(autouse=True)
def _mlflow_level_kept(monkeypatch):
    """setup(-q) sets MLFLOW_LOGGING_LEVEL where it is unset: not for the tests after these."""
    monkeypatch.setenv("MLFLOW_LOGGING_LEVEL", os.environ.get("MLFLOW_LOGGING_LEVEL", "INFO"))


def flags(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_flags(parser)
    return parser.parse_args(list(argv))


def test_quiet_shows_warnings_only_and_verbose_debug_lines(capsys):
    for argv, shown in [((), ["info"]), (("-q",), []), (("-v",), ["debug", "info"])]:
        setup(flags(*argv))
        log.debug("debug")
        log.info("info")
        log.warning("warning: w")
        out, err = capsys.readouterr()
        assert out.split() == shown and err == "warning: w\n"


def test_lines_reach_the_stream_in_place_when_written(capsys, monkeypatch):
    """A launch replaces sys.stdout with a copy into launch.log after the logger is set up."""
    import io

    setup(flags())
    copy = io.StringIO()
    monkeypatch.setattr("sys.stdout", copy)
    log.info("grid quickstart: 48 trials")
    assert copy.getvalue() == "grid quickstart: 48 trials\n"


def test_the_commands_take_v_and_q():
    from nerfloc_core.cli.parsers import localise
    from orchestrator.launch import parse_args as launch_args

    assert localise().parse_args(["--dataset", "procedural", "-q"]).quiet
    assert launch_args(["experiments/quickstart.yaml", "-v"]).verbose


def test_a_command_passes_its_level_on_to_the_commands_it_starts(monkeypatch, tmp_path):
    from orchestrator import sensitivity

    for argv, passed in [((), []), (("-q",), ["-q"]), (("-v",), ["-v"])]:
        setup(flags(*argv))
        assert level_flags() == passed
    started = []
    monkeypatch.setattr(sensitivity.subprocess, "call", lambda command: started.append(command) or 0)
    setup(flags("-q"))
    sensitivity.launch({"name": "g"}, tmp_path / "baseline", [])
    assert started[0][-1] == "-q"


def test_library_modules_print_through_the_same_setup(capsys):
    import logging

    setup(flags("-q"))
    logging.getLogger("orchestrator.recorder").info("trials: 1 of 2 done")
    logging.getLogger("nerfloc_core.photo").warning("warning: low PSNR")
    assert capsys.readouterr() == ("", "warning: low PSNR\n")
