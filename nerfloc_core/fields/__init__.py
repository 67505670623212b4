"""Radiance fields: points and view directions in, colour and density out (:class:`Field`)."""

from nerfloc_core.fields.base import Field
from nerfloc_core.fields.grid import GridField
from nerfloc_core.fields.io import CheckpointError, load_field, save_field

__all__ = ["Field", "GridField", "CheckpointError", "load_field", "save_field"]
