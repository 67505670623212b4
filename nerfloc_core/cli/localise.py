"""``nerfloc localise`` (``python -m nerfloc_core.localise``): one localisation trial.

    nerfloc localise --dataset procedural --field procedural --sampler MSERrand \\
        --n-poses 45 --n-pixels 100 --n-pts 16 --seed 0 --json out.json --figure out.png
    nerfloc localise --data-root DATA --dataset lego --checkpoint field.pt --image photo.png

It builds a :class:`~nerfloc_core.localise.TrialConfig` from the flags (:func:`.parsers.localise`),
loads the dataset and the field, runs Algorithm 1 (or, with ``--image``, :mod:`nerfloc_core.photo`),
prints a summary and writes the result (``--json``) and a figure (``--figure``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch
from pydantic import ValidationError

from nerfloc_core.cli import parsers
from nerfloc_core.cli.flags import settings
from nerfloc_core.fields.base import Field
from nerfloc_core.logs import log as logger, setup
from nerfloc_core.localise import (QUERY_SPLIT, TEN_PERCENT, TrialConfig, TrialResult, describe, field_device,
                                   load_trial_dataset, run_trial)
from nerfloc_core.photo import PhotoEstimate, localise_photo, psnr_warning, save_photo_figure, summary as photo_summary
from nerfloc_core.scene import SceneDataset


def load_trial_field(args, dataset: SceneDataset, device) -> tuple[Field, dict]:
    """(the field named on the command line: ``--checkpoint PATH`` or ``--field procedural``
    (procedural scenes), its checkpoint's metadata: ``{}`` for the procedural field)."""
    if args.field == "procedural":
        if dataset.source != "procedural":
            raise SystemExit("--field procedural is only known for the procedural scenes")
        from nerfloc_core.datasets.procedural import exact_field

        return exact_field(dataset).to(device), {}
    if args.checkpoint is None:
        raise SystemExit("give --checkpoint PATH (a trained field) or --field procedural (procedural scenes)")
    from nerfloc_core.fields.io import finite_field, load_field

    field, metadata = load_field(args.checkpoint, device=device)[:2]
    return finite_field(field, args.checkpoint), metadata


def summary(result: TrialResult) -> str:
    c = result.config
    return "\n".join([
        f"{c.dataset} view {result.query_view}: {c.sampler} {c.mode}, {c.n_poses} poses x "
        f"{result.n_pixels_rendered} pixels x {c.n_pts} pts, {c.iterations} iterations, seed {c.seed}"
        + ("" if c.replicate is None else f", replicate {c.replicate}"),
        f"error {result.error_pct:.2f}%  TE {result.translation_error_pct:.2f}%  RE {result.rotation_error_pct:.2f}%"
        f"  rotation {result.rotation_error_deg:.2f} deg",
        f"forward passes {result.forward_passes:,} (to <=10%: "
        f"{'never' if result.forward_passes_to_10pct is None else f'{result.forward_passes_to_10pct:,}'})"
        f"  wall {result.wall_seconds:.1f} s",
    ])


@torch.no_grad()
def save_figure(result: TrialResult, field: Field, dataset: SceneDataset, path: str | Path) -> None:
    """Observed image with the last iteration's pixels, the render at the best estimate, error vs iteration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nerfloc_core.render.renderer import render_image

    observed = dataset.split(QUERY_SPLIT)[0][result.query_view].numpy()
    best = torch.tensor(result.top_poses[0], dtype=torch.float32, device=field_device(field))
    rendered = render_image(field, dataset.camera, best, result.config.n_pts).clamp(0, 1).cpu().numpy()
    pixels = np.array(result.pixels)
    figure, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    axes[0].imshow(observed)
    axes[0].scatter(pixels[:, 1], pixels[:, 0], s=4, c="red")
    axes[0].set_title(f"observed view {result.query_view}, {len(pixels)} {result.config.sampler} pixels")
    axes[1].imshow(rendered)
    axes[1].set_title(f"render at the best estimate ({result.error_pct:.2f}% error)")
    for axis in axes[:2]:
        axis.axis("off")
    plot_errors(axes[2], [r.iteration for r in result.iterations], result.iterations, TEN_PERCENT, "iteration",
                "top-5 error")
    write_figure(figure, path)


def plot_errors(axis, steps: list[int], records: list, threshold: float, xlabel: str, title: str) -> None:
    """Section 5.1's errors of ``records`` (each with error_pct, translation_error_pct,
    rotation_error_pct; None drawn as a gap) against ``steps``, log scale, ``threshold`` dotted."""
    for key, label in [("error_pct", "error"), ("translation_error_pct", "TE"), ("rotation_error_pct", "RE")]:
        values = [math.nan if getattr(r, key) is None else getattr(r, key) for r in records]
        axis.plot(steps, values, marker="o", ms=3, label=label)
    axis.axhline(threshold, color="grey", ls=":", lw=1)
    axis.set(xlabel=xlabel, ylabel="% (of max distance / of 180 deg)", yscale="log", title=title)
    axis.legend()


def write_figure(figure, path: str | Path) -> None:
    """Lay out, write (folders made) and close a matplotlib figure."""
    import matplotlib.pyplot as plt

    figure.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)


def photo_main(args, config: TrialConfig, field: Field, dataset: SceneDataset, metadata: dict | None = None
               ) -> PhotoEstimate:
    """The ``--image`` branch: print the estimate, write it as JSON (``--json``, default
    ``<photo>.pose.json``) and the figure (``--figure``, default ``<photo>.pose.png``)."""
    found, scene = localise_photo(config, field, dataset, args.image, args.focal, args.device)
    logger.info(photo_summary(found))
    warning = psnr_warning(metadata or {}, config.n_pts)
    if warning:
        logger.warning(warning)
    json_path = Path(args.json or Path(args.image).with_suffix(".pose.json"))
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(found.to_dict(), indent=1))
    figure_path = Path(args.figure or Path(args.image).with_suffix(".pose.png"))
    save_photo_figure(found, field, scene, config.n_pts, figure_path)
    logger.info(f"wrote {json_path} and {figure_path}")
    return found


def main(argv=None) -> TrialResult | PhotoEstimate:
    args = parsers.localise().parse_args(argv)
    setup(args)
    try:
        config = TrialConfig(**settings(args, "TrialConfig"))
        dataset = load_trial_dataset(args.dataset, args.format, args.data_root, query_images=args.image is None,
                                     cache=args.models)
        field, metadata = load_trial_field(args, dataset, args.device)
        if args.image is not None:
            return photo_main(args, config, field, dataset, metadata)
        result = run_trial(config, field, dataset, device=args.device)
    except ValidationError as error:  # bad settings, named
        raise SystemExit(f"error: invalid settings:\n{describe(error)}") from None
    except ValueError as error:  # DatasetError included: bad files or settings that do not fit the scene, named
        raise SystemExit(f"error: {error}") from None
    logger.info(summary(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result.to_dict(), indent=1))
    if args.figure:
        save_figure(result, field, dataset, args.figure)
    return result
