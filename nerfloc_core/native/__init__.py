"""Native CPU kernels: small C files built with the machine's C compiler for its own CPU
(``-march=native``) the first time a process needs them, cached on disk, loaded with ctypes.

One kernel so far, ``grid_render.c``: a grid field's rays rendered in one pass (sample points,
lookup, colour MLP, compositing): the grid's largest trials 2.2x (fern) and 2.6x (lego) faster
than on the compiled torch path, on one core (BENCHMARKS.md, session 8), where inductor and
numba had not beaten torch. The torch path stays the reference:
``NERFLOC_NATIVE=off`` turns the kernels off (default ``on``), and where no compiler works they
warn once and the torch path runs.

The build takes about a second; its library is cached under ``$NERFLOC_NATIVE_CACHE`` (default
``~/.cache/nerfloc/native``) by a hash of the source, the flags, the compiler and the CPU's
model and flags, so machines sharing a home directory each build their own.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import subprocess
import tempfile
import warnings
from pathlib import Path

SOURCE_DIR = Path(__file__).resolve().parent
NATIVE_ENV = "NERFLOC_NATIVE"
CACHE_ENV = "NERFLOC_NATIVE_CACHE"
FLAGS = ["-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-std=gnu11", "-shared", "-fPIC"]
# (-ffp-contract=off: points and coordinates round as torch's separate operations do, which keeps
# renders within 1e-6 of the torch path; the sums use fused multiply-adds explicitly)
if platform.machine() in ("x86_64", "AMD64"):
    FLAGS.append("-mprefer-vector-width=512")  # where AVX-512 is there, use its whole width


def enabled() -> bool:
    """Whether native kernels may run: ``$NERFLOC_NATIVE`` is on (the default) or off."""
    setting = os.environ.get(NATIVE_ENV, "on").strip().lower() or "on"
    if setting not in ("on", "off"):
        raise ValueError(f"${NATIVE_ENV} must be on or off, got {setting!r}")
    return setting == "on"


def cpu_identity() -> str:
    """The CPU's model and feature flags (what ``-march=native`` builds for)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        return "\n".join(sorted({line for line in lines if line.startswith(("model name", "flags", "Features"))}))
    except OSError:
        return f"{platform.machine()} {platform.processor()}"


def cache_dir() -> Path:
    """Where built libraries are kept: ``$NERFLOC_NATIVE_CACHE``, else ``~/.cache/nerfloc/native``
    (a temporary folder where that cannot be made)."""
    folder = Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "nerfloc" / "native")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        folder = Path(tempfile.gettempdir()) / f"nerfloc-native-{os.getuid()}"
        folder.mkdir(parents=True, exist_ok=True)
    return folder


def build(name: str) -> Path:
    """Build ``<name>.c`` into a shared library (cached; atomic, so concurrent workers are safe)
    and return its path. Raises RuntimeError with the compiler's message when it fails."""
    source = SOURCE_DIR / f"{name}.c"
    compiler = os.environ.get("CC", "cc")
    try:
        version = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.TimeoutExpired) as error:
        raise RuntimeError(f"no C compiler ({compiler}): {error}") from error
    key = hashlib.sha256("\0".join([source.read_text(), " ".join(FLAGS), compiler, version, cpu_identity()])
                         .encode()).hexdigest()[:16]
    library = cache_dir() / f"{name}-{key}.so"
    if library.exists():
        return library
    partial = library.with_suffix(f".{os.getpid()}.tmp")
    result = subprocess.run([compiler, *FLAGS, str(source), "-o", str(partial), "-lm"], capture_output=True,
                            text=True, timeout=300)
    if result.returncode != 0:
        partial.unlink(missing_ok=True)
        raise RuntimeError(f"{compiler} failed on {source.name}: {result.stderr.strip()[-2000:]}")
    os.replace(partial, library)
    return library


@functools.cache
def library(name: str) -> ctypes.CDLL | None:
    """The loaded kernel ``name``, or None (with one warning) where it cannot be built here."""
    try:
        return ctypes.CDLL(str(build(name)))
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as error:
        warnings.warn(f"native kernel {name}: {error}; using the torch path", RuntimeWarning, stacklevel=2)
        return None
