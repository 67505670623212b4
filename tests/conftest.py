"""Shared test settings: where the real datasets live, and CPU determinism."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from nerfloc_core.logs import setup

REPO = Path(__file__).resolve().parents[1]


def shared_data_root() -> Path:
    """The real datasets: $NERFLOC_DATA_ROOT, else ../shared/datasets beside the checkout."""
    return Path(os.environ.get("NERFLOC_DATA_ROOT", REPO.parent / "shared" / "datasets"))


@pytest.fixture(scope="session")
def data_root() -> Path:
    root = shared_data_root()
    if not (root / "nerf_synthetic" / "lego").is_dir():
        pytest.fail(f"real datasets not found under {root}; set NERFLOC_DATA_ROOT")
    return root


# The suite runs the eager kernels (also in the Ray workers it starts, which inherit this), so that
# no test's numbers depend on how many rows the process has rendered before it; the compiled
# kernels have their own tests (tests/test_compiling.py).
os.environ.setdefault("NERFLOC_COMPILE", "never")


@pytest.fixture(autouse=True)
def _command_output():
    """The modules' lines printed as a command prints them (nerfloc_core.logs.setup at the default level)."""
    setup()


@pytest.fixture(autouse=True)
def _deterministic_torch():
    torch.manual_seed(0)
    yield
