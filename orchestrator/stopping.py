"""Stop signals during a launch: the first (SIGINT, SIGTERM, SIGHUP) stops it as Ctrl-C does,
a second ends the process at once, once the results buffer being written is written."""

from __future__ import annotations

import os
import signal

from nerfloc_core.logs import log as logger


class Stopped(KeyboardInterrupt):
    """A stop signal (SIGINT, SIGTERM, SIGHUP) reached the launch: it stops as on Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # what a terminal, docker stop or Slurm send
STOPPING = {"caught": False, "signum": None, "writing": False, "deferred": None}


def catch_stop_signals() -> None:
    """Make every stop signal raise Stopped in the main thread (again after ray.init, whose driver
    sets its own SIGTERM handler and an abort-dump handler)."""
    STOPPING["caught"] = True
    for number in STOP_SIGNALS:
        signal.signal(number, on_stop_signal)


def on_stop_signal(signum: int, frame) -> None:
    """The first stop signal raises Stopped; a later one ends the process at once (once the
    results buffer being written is written), with no traceback."""
    if signum == signal.SIGHUP:  # the terminal is gone: writing to it would fail
        for fd in (1, 2):
            if os.isatty(fd):
                os.dup2(os.open(os.devnull, os.O_WRONLY), fd)
    if STOPPING["signum"] is None:
        STOPPING["signum"] = signum
        raise Stopped(signum)
    if STOPPING["writing"]:
        STOPPING["deferred"] = signum
        return
    exit_now(signum)


def exit_now(signum: int) -> None:
    logger.warning(f"\n{signal.Signals(signum).name} again: exiting now; the trials written are kept and the next "
                   "launch closes this launch's MLflow run")
    os._exit(128 + signum)
