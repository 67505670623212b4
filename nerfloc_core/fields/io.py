"""Field checkpoints: this project's own (``field.pt`` + ``field.json``) and nerf-pytorch ``.tar`` files.

A project checkpoint is a ``torch.save`` dict ``{"format", "field_type", "config", "state_dict",
"metadata"}``, loadable with ``weights_only=True``; the metadata is also written beside it as JSON
(same name, ``.json``) for people and scripts to read.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from nerfloc_core.fields.base import Field
from nerfloc_core.fields.grid import GridField
from nerfloc_core.fields.nerf_mlp import NeRFMLP, load_nerf_pytorch
from nerfloc_core.files import atomic_path

FORMAT = "nerfloc-field/1"
FIELD_TYPES = {GridField.field_type: GridField, NeRFMLP.field_type: NeRFMLP}


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable or inconsistent; the message names the file."""


def finite_field(field: Field, location: str) -> Field:
    """The field, if every weight is finite; else CheckpointError naming them (NaN weights render
    plausible-looking errors)."""
    bad = [name for name, tensor in field.state_dict().items()
           if tensor.is_floating_point() and not torch.isfinite(tensor).all()]
    if bad:
        raise CheckpointError(f"field {location} has non-finite (NaN or inf) weights in {', '.join(bad[:5])}")
    return field


def save_field(field: Field, path: str | Path, metadata: dict | None = None) -> Path:
    """Write ``field`` (its type, config and weights) and ``metadata`` to ``path``, and the metadata
    to ``path`` with suffix ``.json``. Returns ``path``."""
    path = Path(path)
    if field.field_type not in FIELD_TYPES:
        raise ValueError(f"cannot save a field of type {field.field_type!r}; known: {sorted(FIELD_TYPES)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    metadata = dict(metadata or {})
    state = {name: tensor.detach().cpu() for name, tensor in field.state_dict().items()}
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, "field_type": field.field_type, "config": field.config(),
                    "state_dict": state, "metadata": metadata}, tmp)
    path.with_suffix(".json").write_text(json.dumps(metadata, indent=2) + "\n")
    return path


def load_field(path: str | Path, device: str | torch.device = "cpu", network: str = "coarse"
               ) -> tuple[Field, dict]:
    """(field in eval mode on ``device``, metadata) from a project checkpoint, or from a nerf-pytorch
    ``.tar`` checkpoint (its ``network``: coarse or fine; metadata then holds ``global_step``)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"field checkpoint not found: {path}")
    if path.stat().st_size == 0:
        raise CheckpointError(f"field checkpoint {path} is empty (0 bytes)")
    try:
        saved = torch.load(path, map_location=device, weights_only=True)
    except Exception as error:  # torch raises several types for truncated or foreign files
        raise CheckpointError(f"cannot read field checkpoint {path}: {type(error).__name__}: {error}") from error
    if isinstance(saved, dict) and "network_fn_state_dict" in saved:
        field = load_nerf_pytorch(path, network=network, device=device)
        return field, {"field_type": field.field_type, "source": "nerf-pytorch", "network": network,
                       "global_step": int(saved.get("global_step", 0))}
    if not isinstance(saved, dict) or saved.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a nerfloc field checkpoint (expected format {FORMAT!r}) "
                              "nor a nerf-pytorch checkpoint")
    missing = sorted({"field_type", "config", "state_dict", "metadata"} - set(saved))
    if missing:
        raise CheckpointError(f"{path}: a {FORMAT} checkpoint without {missing}")
    if saved["field_type"] not in FIELD_TYPES:
        raise CheckpointError(f"{path}: unknown field type {saved['field_type']!r}; known: {sorted(FIELD_TYPES)}")
    try:
        field = FIELD_TYPES[saved["field_type"]](**saved["config"])
    except (TypeError, ValueError, IndexError, KeyError) as error:
        raise CheckpointError(f"{path}: its config {saved['config']!r} does not make a {saved['field_type']} field: "
                              f"{type(error).__name__}: {error}") from error
    try:
        field.load_state_dict(saved["state_dict"])
    except (RuntimeError, TypeError, AttributeError) as error:
        raise CheckpointError(f"{path}: weights do not fit the field's config: {error}") from error
    return field.to(device).eval(), saved["metadata"]
