"""The commands' output: one ``logging`` logger, ``nerfloc``, set up once per command by :func:`setup`.

Info lines go to standard output and warnings and errors to standard error, each looked up when
the line is written (so a launch's copy of its output into launch.log sees them). ``-v`` shows
debug lines too, ``-q`` warnings and errors only (:func:`add_flags`).
"""

from __future__ import annotations

import argparse
import logging
import sys

log = logging.getLogger("nerfloc")


class StandardStreams(logging.Handler):
    """Info and below to ``sys.stdout``, warnings and above to ``sys.stderr``, flushed per line."""

    def emit(self, record: logging.LogRecord) -> None:
        stream = sys.stderr if record.levelno >= logging.WARNING else sys.stdout
        try:
            stream.write(self.format(record) + "\n")
            stream.flush()
        except Exception:  # noqa: BLE001 - output never stops a command
            self.handleError(record)


def add_flags(parser: argparse.ArgumentParser) -> None:
    """``-v`` (debug lines too) and ``-q`` (warnings and errors only) on a command's parser."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("-v", "--verbose", action="store_true", help="show debug lines too")
    group.add_argument("-q", "--quiet", action="store_true", help="show warnings and errors only")


def setup(args: argparse.Namespace | None = None) -> logging.Logger:
    """The ``nerfloc`` logger at the level of ``args``' -v/-q (info without them), printing bare
    messages through :class:`StandardStreams`; calling it again replaces the earlier setting."""
    level = logging.DEBUG if getattr(args, "verbose", False) else \
        logging.WARNING if getattr(args, "quiet", False) else logging.INFO
    for handler in list(log.handlers):
        log.removeHandler(handler)
    handler = StandardStreams()
    handler.setFormatter(logging.Formatter("%(message)s"))
    log.addHandler(handler)
    log.setLevel(level)
    log.propagate = False
    return log
