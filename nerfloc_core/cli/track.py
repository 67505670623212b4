"""``nerfloc track`` (``python -m nerfloc_core.track``): tracking a sequence of frames.

    nerfloc track --dataset procedural --field procedural --sampler MSERrand --frames 10 --json out.json
    nerfloc track --dataset fern --checkpoint fern.pt --sequence views --split all --frames 8
    nerfloc track --dataset lego --checkpoint lego.pt --images my_frames/

The sequence (``--sequence``): ``path`` (default; a smooth path rendered from the field from test
view ``--start-view``), ``views`` (the dataset's ``--split`` views in name order) or ``folder``
(the photos in ``--images``, no ground truth; the default when ``--images`` is given). Every frame
runs the trial the flags describe (``--first-iterations`` for the first), later frames from the
motion model (``--motion-rotation-deg``, ``--motion-translation``, ``--no-velocity``). It prints
a line per frame, writes every frame's pose (OpenGL and OpenCV axes), errors and forward passes
(``--json``) and a figure of the trajectory and the errors (``--figure``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from nerfloc_core.cli import parsers
from nerfloc_core.cli.flags import settings
from nerfloc_core.cli.localise import load_trial_field, plot_errors, write_figure
from nerfloc_core.localise import TrialConfig, describe, load_trial_dataset
from nerfloc_core.logs import log as logger, setup
from nerfloc_core.track import (LOST_PCT, MotionModel, TrackResult, folder_sequence, path_sequence, track_sequence,
                                view_sequence)


def load_sequence(args, field, dataset):
    kind = args.sequence or ("folder" if args.images else "path")
    if kind == "folder":
        if args.images is None:
            raise ValueError("--sequence folder needs --images DIR")
        return folder_sequence(args.images, dataset.camera, args.focal)
    if args.images is not None:
        raise ValueError(f"--images is for --sequence folder, not {kind}")
    if kind == "views":
        return view_sequence(dataset, args.split, args.frames, args.start_view)
    return path_sequence(field, dataset, args.frames, args.start_view, args.path_rotation_deg, args.path_translation)


def dataset_options(args) -> dict:
    """Loader options: the procedural scenes render the images a sequence reads (none for a path
    or a folder, the split's for views) at ``--resolution``."""
    if args.format not in (None, "procedural") or not args.dataset.startswith("procedural"):
        return {}
    views = (args.sequence or ("folder" if args.images else "path")) == "views"
    splits = (("train", "test") if args.split == "all" else (args.split,)) if views else ()
    return {"splits": splits} | ({} if args.resolution is None else {"resolution": args.resolution})


def run(args) -> tuple[TrackResult, object, object]:
    config = TrialConfig(**settings(args, "TrialConfig"))
    noise = {name: value for name, value in [("rotation_deg", args.motion_rotation_deg),
                                             ("translation", args.motion_translation)] if value is not None}
    motion = MotionModel(**noise, constant_velocity=not args.no_velocity)
    if args.frames < 2:
        raise ValueError(f"a sequence needs at least 2 frames, --frames is {args.frames}")
    dataset = load_trial_dataset(args.dataset, args.format, args.data_root, **dataset_options(args))
    field, _ = load_trial_field(args, dataset, args.device)
    sequence = load_sequence(args, field, dataset)
    tracked = track_sequence(config, field, dataset, sequence, motion, args.first_iterations, args.device)
    return tracked, sequence, dataset


def number(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def summary(result: TrackResult) -> str:
    c = result.config
    lines = [f"{c.dataset} {result.source}: {len(result.frames)} frames, {c.sampler} {c.mode}, {c.n_poses} poses x "
             f"{c.n_pixels} pixels x {c.n_pts} pts, seed {c.seed}; motion noise {result.motion.rotation_deg} deg, "
             f"{result.motion.translation}" + ("" if result.motion.constant_velocity else ", no velocity"),
             "frame  name            error%   TE%    RE%   rot deg  forward passes  position (OpenGL, world)"]
    for f in result.frames:
        position = " ".join(f"{v: .3f}" for v in np.array(f.pose_opengl)[:3, 3])
        lines.append(f"{f.frame:5d}  {f.name[:14]:14s} {number(f.error_pct):>7s} {number(f.translation_error_pct):>6s} "
                     f"{number(f.rotation_error_pct):>6s} {number(f.rotation_error_deg):>8s}  {f.forward_passes:>14,}  "
                     f"{position}")
    numbers = result.summary_numbers()
    lines.append(f"after the first frame: mean error {number(numbers['mean_error_pct_after_first'])}%, "
                 f"frames lost (> {LOST_PCT:g}%) {'-' if numbers['frames_lost'] is None else numbers['frames_lost']}; "
                 f"forward passes per frame {numbers['forward_passes_per_frame']:,.0f}")
    return "\n".join(lines)


def save_figure(result: TrackResult, path: str | Path) -> None:
    """The trajectory seen from above (world x, y of the estimates and the truth) and the error per frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    estimated = np.array([f.pose_opengl for f in result.frames])[:, :3, 3]
    figure, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    axes[0].plot(estimated[:, 0], estimated[:, 1], "o-", ms=3, label="estimate")
    if all(f.truth_opengl is not None for f in result.frames):
        truth = np.array([f.truth_opengl for f in result.frames])[:, :3, 3]
        axes[0].plot(truth[:, 0], truth[:, 1], "s--", ms=3, label="ground truth")
    axes[0].plot(*estimated[0, :2], "k*", ms=10, label="first frame")
    axes[0].set(xlabel="world x", ylabel="world y", title="camera positions, top view")
    axes[0].set_aspect("equal", adjustable="datalim")
    axes[0].legend()
    plot_errors(axes[1], [f.frame for f in result.frames], result.frames, LOST_PCT, "frame", "top-5 error per frame")
    write_figure(figure, path)


def main(argv=None) -> TrackResult:
    args = parsers.track().parse_args(argv)
    setup(args)
    try:
        result = run(args)[0]
    except ValidationError as error:  # bad trial settings, named
        raise SystemExit(f"error: invalid settings:\n{describe(error)}") from None
    except ValueError as error:  # DatasetError included: bad files, frames or settings, named
        raise SystemExit(f"error: {error}") from None
    logger.info(summary(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result.to_dict(), indent=1))
    if args.figure:
        save_figure(result, args.figure)
    return result
