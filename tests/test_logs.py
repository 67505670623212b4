"""The commands' output goes through the ``nerfloc`` logger, with -v and -q."""

import argparse

from nerfloc_core.logs import add_flags, log, setup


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
    from nerfloc_core.localise_cli import parse_args
    from orchestrator.launch import parse_args as launch_args

    assert parse_args(["--dataset", "procedural", "-q"]).quiet
    assert launch_args(["experiments/quickstart.yaml", "-v"]).verbose
