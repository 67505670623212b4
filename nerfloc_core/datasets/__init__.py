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
FOLDERS = {"blender": "nerf_synthetic", "llff": "nerf_llff_data", "nerfstudio": "nerfstudio"}
LOADERS = {"blender": load_blender, "llff": load_llff, "nerfstudio": load_nerfstudio}
KNOWN_FORMATS = {
    "lego": "blender", "drums": "blender", "chair": "blender",
    "fern": "llff", "flower": "llff",
    "procedural": "procedural", "procedural_forward": "procedural",
}

__all__ = ["DatasetError", "dataset_format", "load_dataset", "resolve_data_root", "load_blender", "load_llff",
           "load_nerfstudio"]


def resolve_data_root(cli_value: str | Path | None = None) -> Path:
    """The data root: a command-line value if given, else ``$NERFLOC_DATA_ROOT``, else ``./data``."""
    return Path(cli_value or os.environ.get(DATA_ROOT_ENV) or DEFAULT_DATA_ROOT)


def dataset_format(name: str, format: str | None = None) -> str:
    """The format of a scene: given, or known from its name."""
    if format is not None:
        return format
    if name not in KNOWN_FORMATS:
        raise ValueError(f"unknown dataset {name!r}: give its format ('blender', 'llff' or 'nerfstudio'); known: {sorted(KNOWN_FORMATS)}")
    return KNOWN_FORMATS[name]


def load_dataset(name: str, format: str | None = None, data_root: str | Path | None = None,
                 **options) -> SceneDataset:
    """Load scene ``name`` (e.g. ``lego``, ``fern``, ``procedural``) in ``format`` from the data root.

    ``options`` go to the format's loader (``downscale`` for Blender, ``factor`` and ``ndc`` for
    LLFF, ``test_every``, ``near``, ``far`` for nerfstudio, ``resolution`` and view counts for the
    procedural scenes).
    """
    format = dataset_format(name, format)
    if format == "procedural":
        from nerfloc_core.datasets.procedural import load_procedural

        return load_procedural(forward=name.endswith("_forward"), **options)
    if format not in FOLDERS:
        raise ValueError(f"unknown dataset format {format!r}; known: {sorted(FOLDERS) + ['procedural']}")
    folder = resolve_data_root(data_root) / FOLDERS[format] / name
    if not folder.is_dir():
        raise DatasetError(f"dataset folder not found: {folder} (set the data root with --data-root or ${DATA_ROOT_ENV})")
    return LOADERS[format](folder, **options)
