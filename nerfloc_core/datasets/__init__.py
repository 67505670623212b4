"""Dataset loaders, one per format, each returning a :class:`~nerfloc_core.scene.SceneDataset`.

Real scenes live under a data root in the standard layout: ``<root>/nerf_synthetic/<scene>/``
(Blender), ``<root>/nerf_llff_data/<scene>/`` (LLFF) and ``<root>/nerfstudio/<scene>/``
(nerfstudio ``transforms.json``). The built-in procedural scenes need no
files.
"""

from __future__ import annotations

import os
from pathlib import Path

from nerfloc_core.datasets.blender import load_blender
from nerfloc_core.datasets.images import DatasetError
from nerfloc_core.datasets.llff import load_llff
from nerfloc_core.datasets.nerfstudio import load_nerfstudio
from nerfloc_core.scene import SceneDataset

DATA_ROOT_ENV = "NERFLOC_DATA_ROOT"
DEFAULT_DATA_ROOT = "./data"
FOLDERS = {"blender": "nerf_synthetic", "llff": "nerf_llff_data", "nerfstudio": "nerfstudio"}  # under the data root
LOADERS = {"blender": load_blender, "llff": load_llff, "nerfstudio": load_nerfstudio}
FORMATS = (*LOADERS, "procedural")
KNOWN_FORMATS = {
    "lego": "blender", "drums": "blender", "chair": "blender",
    "fern": "llff", "flower": "llff",
    "procedural": "procedural", "procedural_forward": "procedural",
}

__all__ = ["DatasetError", "dataset_format", "load_dataset", "resolve_data_root", "scene_folder", "format_loader",
           "load_blender", "load_llff", "load_nerfstudio"]


def resolve_data_root(cli_value: str | Path | None = None, default: str | Path | None = None) -> Path:
    """The data root: a command-line value if given, else ``$NERFLOC_DATA_ROOT``, else ``default``
    (a grid's ``data_root``), else ``./data``."""
    return Path(cli_value or os.environ.get(DATA_ROOT_ENV) or default or DEFAULT_DATA_ROOT)


def dataset_format(name: str, format: str | None = None) -> str:
    """The format of a scene: given, or known from its name."""
    if format is not None:
        return format
    if name not in KNOWN_FORMATS:
        raise ValueError(f"unknown dataset {name!r}: give its format ('blender', 'llff' or 'nerfstudio'); known: {sorted(KNOWN_FORMATS)}")
    return KNOWN_FORMATS[name]


def scene_folder(name: str, format: str, folder: str | None = None) -> str:
    """A real scene's folder relative to the data root: ``folder`` if given, else the format's
    standard one (``nerf_synthetic/<name>``, ``nerf_llff_data/<name>``, ``nerfstudio/<name>``)."""
    if format not in FOLDERS:
        raise ValueError(f"unknown dataset format {format!r}; known: {list(FORMATS)}")
    return folder or f"{FOLDERS[format]}/{name}"


def format_loader(format: str):
    """The loader function of a format: ``loader(path, **options)``, the procedural one ``loader(forward=..., **options)``."""
    if format == "procedural":
        # imported here: the procedural scenes bring the renderer and fields, which the file formats do not need
        from nerfloc_core.datasets.procedural import load_procedural

        return load_procedural
    if format not in LOADERS:
        raise ValueError(f"unknown dataset format {format!r}; known: {list(FORMATS)}")
    return LOADERS[format]


def load_dataset(name: str, format: str | None = None, data_root: str | Path | None = None,
                 folder: str | None = None, **options) -> SceneDataset:
    """Load scene ``name`` (e.g. ``lego``, ``fern``, ``procedural``) in ``format`` from the data
    root (:func:`resolve_data_root`), in ``folder`` under it (default: :func:`scene_folder`).

    ``options`` go to the format's loader (``downscale`` for Blender, ``factor`` and ``ndc`` for
    LLFF, ``test_every``, ``near``, ``far`` for nerfstudio, ``resolution`` and view counts for the
    procedural scenes).
    """
    format = dataset_format(name, format)
    if format == "procedural":
        return format_loader(format)(forward=name.endswith("_forward"), **options)
    root = resolve_data_root(data_root)
    path = root / scene_folder(name, format, folder)
    if not path.is_dir():
        raise DatasetError(f"dataset {name!r} not found at {path} (data root {root}: set it with --data-root or "
                           f"${DATA_ROOT_ENV})")
    return format_loader(format)(path, **options)
