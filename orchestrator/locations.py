"""Whole files at a local path or a URI pyarrow understands (``file://``, ``s3://``, ``gs://``,
``hdfs://``; other fsspec protocols through pyarrow's fsspec handler), each written so that it
appears whole."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pyarrow as pa
import pyarrow.fs as pafs

from nerfloc_core.files import atomic_path


def open_location(location: str | Path) -> tuple[pafs.FileSystem, str]:
    """(filesystem, path inside it) of a local path or a URI."""
    location = str(location)
    if "://" not in location:
        return pafs.LocalFileSystem(), str(Path(location).resolve())
    try:
        return pafs.FileSystem.from_uri(location)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        import fsspec  # protocols pyarrow has no native filesystem for (memory://, ...)

        fs, path = fsspec.core.url_to_fs(location)
        return pafs.PyFileSystem(pafs.FSSpecHandler(fs)), path


def is_local(fs: pafs.FileSystem) -> bool:
    return isinstance(fs, pafs.LocalFileSystem)


@contextmanager
def published(fs: pafs.FileSystem, path: str) -> Iterator[str]:
    """The path to write the file ``path`` of ``fs`` under, so that it appears whole when the block
    ends: locally a hidden temporary name renamed at the end (``nerfloc_core.files.atomic_path``);
    elsewhere ``path`` itself (object stores publish an object only once its upload completes)."""
    if not is_local(fs):
        fs.create_dir(path.rsplit("/", 1)[0], recursive=True)
        yield path
        return
    with atomic_path(path) as tmp:
        yield str(tmp)


def read_file(fs: pafs.FileSystem, path: str, missing_ok: bool = False) -> bytes | None:
    """The bytes of the file ``path`` of ``fs``; None where there is none and ``missing_ok``
    (else pyarrow's FileNotFoundError/OSError, naming the path)."""
    if missing_ok and fs.get_file_info(path).type == pafs.FileType.NotFound:
        return None
    with fs.open_input_stream(path) as stream:
        return stream.read()


def read_bytes(location: str) -> bytes:
    """The whole file at a path or URI."""
    return read_file(*open_location(location))


def write_bytes(location: str, data: bytes) -> None:
    """Write a whole file at a path or URI, made visible only when complete (:func:`published`)."""
    fs, path = open_location(location)
    with published(fs, path) as target, fs.open_output_stream(target) as stream:
        stream.write(data)


def exists(location: str) -> bool:
    fs, path = open_location(location)
    return fs.get_file_info(path).type != pafs.FileType.NotFound


class Files:
    """Whole files at paths or URIs (read_bytes, write_bytes, exists), for a procedural rendering's cache."""

    read, write, exists = staticmethod(read_bytes), staticmethod(write_bytes), staticmethod(exists)


def local_path(location: str | Path) -> Path | None:
    """The local directory of a location, or None when it is not on a local filesystem."""
    fs, path = open_location(location)
    return Path(path) if is_local(fs) else None
