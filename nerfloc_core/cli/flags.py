"""Flags made from a settings model's fields, without importing the model.

``schemas.json`` holds the JSON schema (``model_json_schema()``) of :class:`~nerfloc_core.localise.TrialConfig`
and :class:`~nerfloc_core.train.TrainConfig`; a field ``n_poses`` becomes ``--n-poses``, its help
the field's docstring (its ``description``), its default and choices the field's. The schema is
read rather than the models imported because those modules import torch, which would make every
``--help`` take seconds. ``python -m nerfloc_core.cli.flags`` rewrites the file from the models;
tests/test_cli.py checks that it matches them.
"""

from __future__ import annotations

import argparse
import importlib
import json
from pathlib import Path

SCHEMAS = Path(__file__).with_name("schemas.json")
MODELS = {"TrialConfig": "nerfloc_core.localise", "TrainConfig": "nerfloc_core.train"}  # model -> its module
TYPES = {"integer": int, "number": float, "string": str}
TRIAL_ALIASES = {"n_poses": "--poses", "n_pixels": "--pixels", "n_pts": "--pts"}  # the flags' earlier spellings


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every flag's help followed by its default, unless it has none (unset or off) or its help names it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        default = action.default
        if not action.option_strings or default is None or default is False or default == argparse.SUPPRESS \
                or "default:" in action.help:
            return action.help
        shown = " ".join(map(str, default)) if isinstance(default, (list, tuple)) else default
        return f"{action.help} (default: {str(shown).replace('%', '%%')})"


def command_parser(name: str, description: str) -> argparse.ArgumentParser:
    """An empty parser for ``nerfloc NAME``."""
    return argparse.ArgumentParser(prog=f"nerfloc {name}", description=description, formatter_class=HelpFormatter)


def schema(model: str) -> dict:
    """The JSON schema of settings model ``model`` (a key of :data:`MODELS`), as ``schemas.json`` holds it."""
    return json.loads(SCHEMAS.read_text())[model]


def config_flags(parser: argparse.ArgumentParser, model: str, skip: tuple[str, ...] = (),
                 aliases: dict[str, str] | None = None) -> None:
    """A flag for every field of ``model`` but those in ``skip``, in a group of their own; a field
    with no default is a required flag; ``aliases`` (field -> flag) adds hidden second spellings."""
    described = schema(model)
    group = parser.add_argument_group(f"{model} settings")
    for name, field in described["properties"].items():
        if name in skip:
            continue
        options = field_options(field) | {"dest": name}
        if name in described.get("required", ()):
            options |= {"required": True, "default": None}
        group.add_argument("--" + name.replace("_", "-"), **options)
        if name in (aliases or {}):
            group.add_argument(aliases[name], **(options | {"help": argparse.SUPPRESS, "default": argparse.SUPPRESS,
                                                            "required": False}))


def field_options(field: dict) -> dict:
    """``add_argument`` options of one field's JSON schema: help, default, type or action, choices."""
    kind = next(option for option in field.get("anyOf", [field]) if option.get("type") != "null")
    default = field.get("default")
    options = {"help": field["description"].replace("%", "%%"),
               "default": tuple(default) if isinstance(default, list) else default}
    if "enum" in kind:
        options["choices"] = kind["enum"]
    if kind["type"] == "boolean":  # --carve-background / --no-carve-background
        return options | {"action": argparse.BooleanOptionalAction}
    if kind["type"] == "array":
        return options | {"type": TYPES[kind["items"]["type"]], "nargs": "+"}
    return options | {"type": TYPES[kind["type"]]}


def settings(args: argparse.Namespace, model: str) -> dict:
    """The settings of ``model`` the flags hold (every flagged field: given or at its default)."""
    return {name: getattr(args, name) for name in schema(model)["properties"] if hasattr(args, name)}


def data_flags(parser: argparse.ArgumentParser) -> None:
    """``--data-root`` and ``--format``: where a dataset is and how it is stored."""
    parser.add_argument("--data-root", default=None, help="folder of the datasets (default: $NERFLOC_DATA_ROOT, "
                                                          "else ./data)")
    parser.add_argument("--format", default=None,
                        help="the dataset's format: blender, llff, nerfstudio or procedural (default: from its name)")


def field_name(name: str) -> str:
    """A ``--field`` value under its one name: ``exact``, the former name, reads as ``procedural``."""
    return "procedural" if name == "exact" else name


def field_flags(parser: argparse.ArgumentParser) -> None:
    """``--checkpoint`` or ``--field procedural``, and ``--device``: the field a command renders."""
    parser.add_argument("--checkpoint", default=None,
                        help="a trained field checkpoint (field.pt, or a nerf-pytorch .tar)")
    parser.add_argument("--field", type=field_name, choices=["procedural"], default=None,
                        help="the procedural scene's own field, instead of a checkpoint (exact, its former name, "
                             "is read too)")
    parser.add_argument("--device", default="cpu", help="torch device to render on")


def write_schemas() -> None:
    """Rewrite ``schemas.json`` from the models (imports them: torch)."""
    schemas = {name: getattr(importlib.import_module(module), name).model_json_schema()
               for name, module in MODELS.items()}
    SCHEMAS.write_text(json.dumps(schemas, indent=1) + "\n")


if __name__ == "__main__":
    write_schemas()
