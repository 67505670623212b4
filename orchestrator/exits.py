"""How a launch ends: its exit codes, and LaunchError (a launch that cannot go on)."""

from __future__ import annotations

EXIT_BAD_GRID, EXIT_MISSING_DATA, EXIT_LOCKED, EXIT_ALL_FAILED, EXIT_AGGREGATE_FAILED = 2, 3, 4, 5, 6
EXIT_RESULTS_UNWRITABLE = 7


class LaunchError(RuntimeError):
    """A launch that cannot go on; the message says why and what to change."""

    def __init__(self, message: str, code: int = EXIT_BAD_GRID):
        super().__init__(message)
        self.code = code

