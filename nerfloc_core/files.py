"""Files that appear whole: write to a temporary name beside the target, then rename.

The one definition of the pattern for local files; ``orchestrator.locations.published`` builds on
it for paths and URIs (object stores publish an object only when its upload completes).
"""

from __future__ import annotations

import ctypes
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def partial_path(path: str | Path) -> Path:
    """The temporary name ``path`` is written under: hidden, beside it, unique to this process
    (``dir/name`` -> ``dir/.name.partial-<pid>``), so readers that skip hidden names never see it."""
    path = Path(path)
    return path.with_name(f".{path.name}.partial-{os.getpid()}")


def remove(path: Path) -> None:
    """Delete a file or a folder tree at ``path``; nothing where there is none."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


RENAME_EXCHANGE, AT_FDCWD = 2, -100  # linux/fs.h, fcntl.h


def exchange(first: Path, second: Path) -> bool:
    """Swap two paths in one atomic step (Linux ``renameat2(RENAME_EXCHANGE)``); False where the
    system or the filesystem cannot."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    return renameat2(AT_FDCWD, os.fsencode(first), AT_FDCWD, os.fsencode(second), RENAME_EXCHANGE) == 0


def replace_path(source: Path, target: Path) -> None:
    """Put ``source`` (a file or a folder) at ``target``, replacing what is there: one atomic
    ``os.replace`` for a file; a folder already at ``target`` is swapped with ``source`` in one
    atomic step where the system can (``exchange``; else moved aside first), then deleted."""
    source, target = Path(source), Path(target)
    if source.is_dir() and target.is_dir() and not target.is_symlink():
        if exchange(source, target):
            remove(source)  # the old folder, now at source's name
            return
        old = target.with_name(f".{target.name}.old-{os.getpid()}")
        remove(old)
        os.replace(target, old)
        os.replace(source, target)
        remove(old)
    else:
        os.replace(source, target)


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path (``partial_path``) to write a file or a folder at; when the block ends
    without an error it replaces ``path`` (``replace_path``); on an error it is deleted and
    ``path`` is left as it was. The parent folder is made if missing.

    >>> with atomic_path(folder / "field.pt") as tmp:   # doctest: +SKIP
    ...     torch.save(state, tmp)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = partial_path(path)
    remove(tmp)
    try:
        yield tmp
        replace_path(tmp, path)
    finally:
        remove(tmp)
