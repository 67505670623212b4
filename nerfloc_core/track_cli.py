"""The command line of tracking a sequence: ``python -m nerfloc_core.track``.

    python -m nerfloc_core.track --dataset procedural --field exact --sampler MSERrand --frames 10 --json out.json
    python -m nerfloc_core.track --dataset fern --checkpoint fern.pt --sequence views --split all --frames 8
    python -m nerfloc_core.track --dataset lego --checkpoint lego.pt --images my_frames/

The sequence (``--sequence``): ``path`` (default; a smooth path rendered from the field from test
view ``--start-view``), ``views`` (the dataset's ``--split`` views in name order) or ``folder``
(the photos in ``--images``, no ground truth; the default when ``--images`` is given). Every frame
runs the trial the flags describe (``--first-iterations`` for the first), later frames from the
motion model (``--motion-rotation-deg``, ``--motion-translation``, ``--no-velocity``). It prints
a line per frame, writes every frame's pose (OpenGL and OpenCV axes), errors and forward passes
(``--json``) and a figure of the trajectory and the errors (``--figure``).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from nerfloc_core.localise import MODES, RESAMPLER_SETTINGS, TrialConfig, describe, load_trial_dataset
from nerfloc_core.localise_cli import load_trial_field
from nerfloc_core.localise.samplers import SAMPLERS
from nerfloc_core.track import (LOST_PCT, MotionModel, TrackResult, folder_sequence, path_sequence, track_sequence,
                                view_sequence)

SEQUENCES = ("path", "views", "folder")


def parse_args(argv=None) -> argparse.Namespace:
    defaults, motion = TrialConfig(dataset=""), MotionModel()
    parser = argparse.ArgumentParser(prog="python -m nerfloc_core.track", description="Track a sequence of frames.")
    parser.add_argument("--data-root", default=None, help="data root (else $NERFLOC_DATA_ROOT, else ./data)")
    parser.add_argument("--dataset", required=True, help="scene name: lego, fern, procedural, ...")
    parser.add_argument("--format", default=None, help="blender, llff, nerfstudio or procedural (default: from the name)")
    parser.add_argument("--resolution", type=int, default=None, help="procedural scenes: image width (default 100)")
    parser.add_argument("--checkpoint", default=None, help="trained field checkpoint")
    parser.add_argument("--field", choices=["exact"], default=None, help="the procedural scene's exact field")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sequence", choices=SEQUENCES, default=None, help="default: folder with --images, else path")
    parser.add_argument("--frames", type=int, default=10, help="frames of a path; at most this many views")
    parser.add_argument("--start-view", type=int, default=0, help="path: its first test view; views: the first one")
    parser.add_argument("--split", default="test", help="views: the split, or 'all' (every split, in name order)")
    parser.add_argument("--path-rotation-deg", type=float, default=2.0,
                        help="path: degrees per frame (object: azimuth, and a quarter of it in elevation; forward: yaw)")
    parser.add_argument("--path-translation", type=float, default=0.02,
                        help="path, forward-facing: shift per frame along the camera's x axis")
    parser.add_argument("--images", default=None, help="folder: a folder of photos, tracked in name order")
    parser.add_argument("--focal", type=float, default=None, help="folder: the photos' focal length in their pixels")
    parser.add_argument("--sampler", default=defaults.sampler, help=f"one of {sorted(SAMPLERS)}")
    parser.add_argument("--mode", default=defaults.mode, choices=MODES)
    parser.add_argument("--poses", type=int, default=defaults.n_poses, help="particles per frame")
    parser.add_argument("--pixels", type=int, default=defaults.n_pixels, help="pixels per frame and iteration")
    parser.add_argument("--pts", type=int, default=defaults.n_pts)
    parser.add_argument("--iterations", type=int, default=defaults.iterations, help="iterations per later frame")
    parser.add_argument("--first-iterations", type=int, default=None, help="iterations of the first frame (default: --iterations)")
    parser.add_argument("--sigma-e", type=float, default=defaults.sigma_e)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--resampler", default=defaults.resampler, choices=sorted(RESAMPLER_SETTINGS))
    parser.add_argument("--motion-rotation-deg", type=float, default=motion.rotation_deg,
                        help="start spread about the prediction (object: on theta and phi; forward: about the camera axes)")
    parser.add_argument("--motion-translation", type=float, default=motion.translation,
                        help="start spread about the prediction (object: on the radius; forward: world translation)")
    parser.add_argument("--no-velocity", action="store_true", help="predict the previous estimate (no constant velocity)")
    parser.add_argument("--json", default=None, help="write the per-frame results here")
    parser.add_argument("--figure", default=None, help="save a PNG: trajectory (top view) and error per frame")
    return parser.parse_args(argv)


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
    config = TrialConfig(dataset=args.dataset, sampler=args.sampler, mode=args.mode, n_poses=args.poses,
                         n_pixels=args.pixels, n_pts=args.pts, iterations=args.iterations, sigma_e=args.sigma_e,
                         seed=args.seed, resampler=args.resampler)
    motion = MotionModel(args.motion_rotation_deg, args.motion_translation, not args.no_velocity)
    if args.frames < 2:
        raise ValueError(f"a sequence needs at least 2 frames, --frames is {args.frames}")
    dataset = load_trial_dataset(args.dataset, args.format, args.data_root, **dataset_options(args))
    field, _ = load_trial_field(args, dataset, args.device)
    sequence = load_sequence(args, field, dataset)
    return track_sequence(config, field, dataset, sequence, motion, args.first_iterations, args.device), sequence, dataset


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
    frames = [f.frame for f in result.frames]
    for key, label in [("error_pct", "error"), ("translation_error_pct", "TE"), ("rotation_error_pct", "RE")]:
        values = [math.nan if getattr(f, key) is None else getattr(f, key) for f in result.frames]
        axes[1].plot(frames, values, marker="o", ms=3, label=label)
    axes[1].axhline(LOST_PCT, color="grey", ls=":", lw=1)
    axes[1].set(xlabel="frame", ylabel="% (of max distance / of 180 deg)", yscale="log", title="top-5 error per frame")
    axes[1].legend()
    figure.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main(argv=None) -> TrackResult:
    args = parse_args(argv)
    try:
        result = run(args)[0]
    except ValidationError as error:  # bad trial settings, named
        raise SystemExit(f"error: invalid settings:\n{describe(error)}") from None
    except ValueError as error:  # DatasetError included: bad files, frames or settings, named
        raise SystemExit(f"error: {error}") from None
    print(summary(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result.to_dict(), indent=1))
    if args.figure:
        save_figure(result, args.figure)
    return result


if __name__ == "__main__":
    main()
