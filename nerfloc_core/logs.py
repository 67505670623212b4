"""The commands' output through ``logging``, set up once per command by :func:`setup`.

A command's own lines go to the ``nerfloc`` logger (:data:`log`); the modules of ``nerfloc_core``
and ``orchestrator`` say theirs through their module loggers (``logging.getLogger(__name__)``).
Info lines go to standard output and warnings and errors to standard error, each looked up when
the line is written (so a launch's copy of its output into launch.log sees them), through
``tqdm.write`` (so that a progress bar stays whole). ``-v`` shows debug lines too, ``-q`` warnings
and errors only (:func:`add_flags`; :func:`level_flags` gives them back to a command started by one).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from tqdm import tqdm

log = logging.getLogger("nerfloc")
LOGGERS = ("nerfloc", "nerfloc_core", "orchestrator")  # the loggers setup() sets (module loggers are below them)


class StandardStreams(logging.Handler):
    """Info and below to ``sys.stdout``, warnings and above to ``sys.stderr``, flushed per line."""

    def emit(self, record: logging.LogRecord) -> None:
        stream = sys.stderr if record.levelno >= logging.WARNING else sys.stdout
        try:
            tqdm.write(self.format(record), file=stream)
            stream.flush()
        except Exception:  # noqa: BLE001 - output never stops a command
            self.handleError(record)


def add_flags(parser: argparse.ArgumentParser) -> None:
    """``-v`` (debug lines too) and ``-q`` (warnings and errors only) on a command's parser."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("-v", "--verbose", action="store_true", help="show debug lines too")
    group.add_argument("-q", "--quiet", action="store_true", help="show warnings and errors only")


def level_flags() -> list[str]:
    """The -v/-q of the level :func:`setup` set (none before it), to pass on to a command this one starts."""
    level = log.level or logging.INFO
    return ["-v"] if level <= logging.DEBUG else ["-q"] if level >= logging.WARNING else []


def setup(args: argparse.Namespace | None = None) -> logging.Logger:
    """The loggers of :data:`LOGGERS` at the level of ``args``' -v/-q (info without them),
    printing bare messages through :class:`StandardStreams`; calling it again replaces the earlier
    setting. With -q MLflow says only its warnings too (``MLFLOW_LOGGING_LEVEL``, unless set).
    Returns the ``nerfloc`` logger."""
    level = logging.DEBUG if getattr(args, "verbose", False) else \
        logging.WARNING if getattr(args, "quiet", False) else logging.INFO
    handler = StandardStreams()
    handler.setFormatter(logging.Formatter("%(message)s"))
    for name in LOGGERS:
        logger = logging.getLogger(name)
        for old in list(logger.handlers):
            logger.removeHandler(old)
        logger.addHandler(handler)
        logger.setLevel(level)
        logger.propagate = False
    if level >= logging.WARNING:  # MLflow's own info lines too (it reads the variable when it is imported)
        os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
        if "mlflow" in sys.modules:
            logging.getLogger("mlflow").setLevel(os.environ["MLFLOW_LOGGING_LEVEL"])
    return log
