"""Native CPU kernels: small C files built with the machine's C compiler for its own CPU
(``-march=native``, or ``$NERFLOC_NATIVE_MARCH``) the first time a process needs them, cached on
disk, verified, loaded with ctypes.

One kernel so far, ``grid_render.c``: a grid field's rays rendered in one pass (sample points,
lookup, colour MLP, compositing). Whether it runs is decided here, in :func:`use_native`:
``$NERFLOC_NATIVE`` = ``on`` / ``off`` / ``auto`` (the default; ``1/0``, ``true/false``,
``yes/no`` are read as on and off). Under ``auto`` the kernel runs only where a short measurement
on this CPU found it faster than the torch path (it is slower than torch on some CPUs: on an AVX2
AMD EPYC it took 0.52-0.59x torch's speed, BENCHMARKS.md, "The render path on every CPU"); the
measurement is cached beside the built library, by the same key. Where no compiler works the
kernels warn once and the torch path runs.

The cache is ``$NERFLOC_NATIVE_CACHE`` (default ``~/.cache/nerfloc/native``), keyed by a hash of
the source, the flags, the compiler and the CPU's model and flags, so machines sharing a home
directory each build their own. It must be private: a folder made 0700 and owned by the user; one
owned by another user, group- or world-writable, or a symlink, is refused with a warning and a
fresh private temporary folder is used instead. Each library's SHA-256 is recorded at build time
in a sidecar (``<library>.sha256``, written atomically) and checked before every load: a
truncated or altered library, or one without its symbol, is rebuilt, never loaded.
"""

from __future__ import annotations

import ctypes
import fcntl
import functools
import hashlib
import json
import os
import platform
import re
import stat
import subprocess
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

SOURCE_DIR = Path(__file__).resolve().parent
NATIVE_ENV = "NERFLOC_NATIVE"
MARCH_ENV = "NERFLOC_NATIVE_MARCH"
CACHE_ENV = "NERFLOC_NATIVE_CACHE"
SPELLINGS = {"on": "on", "1": "on", "true": "on", "yes": "on",
             "off": "off", "0": "off", "false": "off", "no": "off",
             "auto": "auto", "": "auto"}


def setting() -> str:
    """``$NERFLOC_NATIVE`` read as ``"on"``, ``"off"`` or ``"auto"`` (unset: auto); case and
    surrounding spaces ignored. Raises ValueError naming the variable for anything else."""
    raw = os.environ.get(NATIVE_ENV, "auto")
    value = SPELLINGS.get(raw.strip().lower())
    if value is None:
        raise ValueError(f"${NATIVE_ENV} must be on, off or auto (or 1/0, true/false, yes/no), got {raw!r}")
    return value


def march() -> str:
    """The ``-march`` target: ``$NERFLOC_NATIVE_MARCH`` (e.g. ``x86-64-v3`` for an AVX2 build on
    an AVX-512 CPU), else ``native``."""
    value = os.environ.get(MARCH_ENV, "").strip() or "native"
    if not re.fullmatch(r"[A-Za-z0-9._+-]+", value):
        raise ValueError(f"${MARCH_ENV} must be a -march name such as native or x86-64-v3, got {value!r}")
    return value


def flags() -> list[str]:
    """The compiler's flags. -ffp-contract=off: points and coordinates round as torch's separate
    operations do, which keeps renders within 1e-6 of the torch path (the sums use fused
    multiply-adds explicitly). The kernel picks its vector width from the target's ISA."""
    options = ["-O3", f"-march={march()}", "-ffp-contract=off", "-fno-math-errno", "-std=gnu11", "-shared", "-fPIC"]
    if platform.machine() in ("x86_64", "AMD64"):
        options += ["-mprefer-vector-width=512", "-Wno-psabi"]  # where AVX-512 is there, its whole width
    return options


def cpu_identity() -> str:
    """The CPU's model and feature flags (what ``-march=native`` builds for)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        return "\n".join(sorted({line for line in lines if line.startswith(("model name", "flags", "Features"))}))
    except OSError:
        return f"{platform.machine()} {platform.processor()}"


def private_problem(folder: Path) -> str | None:
    """Why ``folder`` cannot hold libraries this process will load (None: it can): it must be a
    real directory (not a symlink), owned by this user, writable by no one else."""
    try:
        info = os.lstat(folder)
    except OSError as error:
        return f"cannot be read ({error})"
    if stat.S_ISLNK(info.st_mode) or not stat.S_ISDIR(info.st_mode):
        return "is not a directory (or is a symlink)"
    if info.st_uid != os.getuid():
        return f"is owned by uid {info.st_uid}, not this user (uid {os.getuid()})"
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"is writable by group or others (mode {stat.S_IMODE(info.st_mode):04o})"
    return None


def make_private(folder: Path) -> str | None:
    """Make ``folder`` (0700), or tighten it to 0700 where it is already private; None where it
    then is, else why not."""
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as error:
        return f"cannot be made ({error})"
    problem = private_problem(folder)
    if problem is None and stat.S_IMODE(os.lstat(folder).st_mode) != 0o700:
        os.chmod(folder, 0o700)
    return problem and f"is refused: it {problem}"


@functools.cache
def fresh_private_dir() -> Path:
    """A new private folder for this process (mkdtemp: unpredictable name, 0700)."""
    return Path(tempfile.mkdtemp(prefix="nerfloc-native-"))


def cache_dir() -> Path:
    """Where built libraries are kept: ``$NERFLOC_NATIVE_CACHE``, else ``~/.cache/nerfloc/native``,
    where it is private (:func:`make_private`); else, with a warning, a fresh private temporary
    folder (so each process builds again), never a predictable shared path."""
    folder = Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "nerfloc" / "native")
    problem = make_private(folder)
    if problem is None:
        return folder
    fresh = fresh_private_dir()
    warnings.warn(f"native kernel cache {folder} {problem}; building in {fresh} instead", RuntimeWarning, stacklevel=2)
    return fresh


def build_key(name: str) -> str:
    """The cache key of kernel ``name``: a hash of its source, the flags, the compiler (and its
    version) and the CPU. Raises RuntimeError where there is no compiler."""
    compiler = os.environ.get("CC", "cc")
    try:
        version = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.TimeoutExpired) as error:
        raise RuntimeError(f"no C compiler ({compiler}): {error}") from error
    source = (SOURCE_DIR / f"{name}.c").read_text()
    return hashlib.sha256("\0".join([source, " ".join(flags()), compiler, version, cpu_identity()])
                          .encode()).hexdigest()[:16]


def sha256_of(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_atomically(path: Path, text: str) -> None:
    """``text`` into ``path`` by a private temporary file renamed over it."""
    partial = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    descriptor = os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
    with os.fdopen(descriptor, "w") as file:
        file.write(text)
    os.replace(partial, path)


def verified(library: Path) -> bool:
    """Whether ``library`` exists and its bytes hash to the SHA-256 its sidecar recorded at build."""
    try:
        recorded = library.with_name(library.name + ".sha256").read_text().strip()
        return library.is_file() and sha256_of(library) == recorded
    except OSError:
        return False


def build(name: str) -> Path:
    """Build ``<name>.c`` into a shared library (cached and verified; atomic, so concurrent workers
    are safe) and return its path. Raises RuntimeError with the compiler's message when it fails."""
    key = build_key(name)
    library = cache_dir() / f"{name}-{key}.so"
    if verified(library):
        return library
    compiler = os.environ.get("CC", "cc")
    source = SOURCE_DIR / f"{name}.c"
    partial = library.with_name(f".{library.name}.{os.getpid()}.tmp")
    result = subprocess.run([compiler, *flags(), str(source), "-o", str(partial), "-lm"], capture_output=True,
                            text=True, timeout=300)
    if result.returncode != 0:
        partial.unlink(missing_ok=True)
        raise RuntimeError(f"{compiler} failed on {source.name}: {result.stderr.strip()[-2000:]}")
    write_atomically(library.with_name(library.name + ".sha256"), sha256_of(partial) + "\n")
    os.replace(partial, library)
    return library


def loaded_with(path: Path, symbol: str) -> ctypes.CDLL | None:
    """The library at ``path`` if it exports ``symbol``, else None (and it is unloaded)."""
    lib = ctypes.CDLL(str(path))
    if hasattr(lib, symbol):
        return lib
    import _ctypes

    _ctypes.dlclose(lib._handle)
    return None


@functools.cache
def library(name: str, symbol: str) -> ctypes.CDLL | None:
    """The loaded kernel ``name`` exporting ``symbol``, or None (with one warning) where it cannot
    be built here. A verified cached library without the symbol is removed and built again once."""
    try:
        for attempt in range(2):
            path = build(name)
            lib = loaded_with(path, symbol)
            if lib is not None:
                return lib
            path.unlink(missing_ok=True)
        raise RuntimeError(f"the library built from {name}.c has no symbol {symbol}")
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as error:
        warnings.warn(f"native kernel {name}: {error}; using the torch path", RuntimeWarning, stacklevel=2)
        return None


def prefer_native(native_seconds: float, torch_seconds: float) -> bool:
    """The rule under ``auto``: the native kernel runs where it took less time than the torch path
    on the same work, measured on this CPU."""
    return native_seconds < torch_seconds


def measured_choice(name: str, measure: Callable[[], tuple[float, float]]) -> dict:
    """The cached measurement of kernel ``name`` against the torch path on this CPU (the record
    beside its library, ``<name>-<key>.choice.json``), made now by ``measure() -> (native_seconds,
    torch_seconds)`` where there is none or it was made with another torch. One process measures
    at a time (a lock file), so that workers starting together do not slow each other's timings."""
    import torch

    folder, key = cache_dir(), build_key(name)
    record_path = folder / f"{name}-{key}.choice.json"
    descriptor = os.open(folder / f"{name}-{key}.lock", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX)
        try:
            record = json.loads(record_path.read_text())
            if record.get("torch") == torch.__version__ and isinstance(record.get("native"), bool):
                return record
        except (OSError, ValueError, AttributeError):
            pass
        native_seconds, torch_seconds = measure()
        record = {"native": prefer_native(native_seconds, torch_seconds), "native_seconds": native_seconds,
                  "torch_seconds": torch_seconds, "torch": torch.__version__, "march": march()}
        write_atomically(record_path, json.dumps(record) + "\n")
        return record
    finally:
        os.close(descriptor)


@functools.cache
def auto_choice(name: str, measure: Callable[[], tuple[float, float]]) -> bool:
    """:func:`measured_choice`'s answer, once per process."""
    return measured_choice(name, measure)["native"]


def use_native(name: str, measure: Callable[[], tuple[float, float]]) -> bool:
    """Whether kernel ``name`` should run here: the one place that decides. ``$NERFLOC_NATIVE`` on:
    yes; off: no; auto (default): where :func:`measured_choice` found it faster on this CPU."""
    value = setting()
    return value == "on" or (value == "auto" and auto_choice(name, measure))
