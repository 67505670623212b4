"""The flags of the science commands, one parser each; this module imports no science (no torch).

``nerfloc localise``, ``track``, ``train``, ``render`` and ``likelihood-study`` (and their
``python -m nerfloc_core.localise`` etc.) read their flags here; their bodies are this package's
modules of the same names. The flags of a TrialConfig or TrainConfig setting are made from the
model's fields (:mod:`.flags`).
"""

from __future__ import annotations

import argparse

from nerfloc_core.cli.flags import TRIAL_ALIASES, command_parser, config_flags, data_flags, field_flags
from nerfloc_core.logs import add_flags

SEQUENCES = ("path", "views", "folder")
AXES = ("x", "y", "z")


def localise() -> argparse.ArgumentParser:
    parser = command_parser("localise", "Run one localisation trial (Algorithm 1) on a test view, or localise a "
                                        "photo (--image).")
    data_flags(parser)
    field_flags(parser)
    parser.add_argument("--models", default="models",
                        help="the launches' models location: a procedural scene's rendering is read from (or kept "
                             "in) it, as a launch's")
    parser.add_argument("--image", default=None, help="localise this photo instead of a test view (no ground truth)")
    parser.add_argument("--focal", type=float, default=None,
                        help="the photo's focal length in its own pixels (default: the dataset camera's field of view)")
    parser.add_argument("--json", default=None, help="write the full result here (--image: default <photo>.pose.json)")
    parser.add_argument("--figure", default=None, help="save a PNG: pixels, render at the estimate, error curve "
                                                       "(--image: default <photo>.pose.png)")
    add_flags(parser)
    config_flags(parser, "TrialConfig", aliases=TRIAL_ALIASES)
    return parser


def track() -> argparse.ArgumentParser:
    parser = command_parser("track", "Track a moving camera: a sequence of frames, each localised from the last "
                                     "estimate. The trial settings apply to every frame.")
    data_flags(parser)
    parser.add_argument("--resolution", type=int, default=None, help="procedural scenes: image width (default 100)")
    field_flags(parser)
    parser.add_argument("--sequence", choices=SEQUENCES, default=None,
                        help="path: rendered from the field; views: the dataset's; folder: --images "
                             "(default: folder with --images, else path)")
    parser.add_argument("--frames", type=int, default=10, help="frames of a path; at most this many views")
    parser.add_argument("--start-view", type=int, default=0, help="path: its first test view; views: the first one")
    parser.add_argument("--split", default="test", help="views: the split, or 'all' (every split, in name order)")
    parser.add_argument("--path-rotation-deg", type=float, default=2.0,
                        help="path: degrees per frame (object: azimuth, and a quarter of it in elevation; "
                             "forward: yaw)")
    parser.add_argument("--path-translation", type=float, default=0.02,
                        help="path, forward-facing: shift per frame along the camera's x axis")
    parser.add_argument("--images", default=None, help="folder: a folder of photos, tracked in name order")
    parser.add_argument("--focal", type=float, default=None, help="folder: the photos' focal length in their pixels")
    parser.add_argument("--first-iterations", type=int, default=None,
                        help="iterations of the first frame (default: --iterations)")
    parser.add_argument("--motion-rotation-deg", type=float, default=None,
                        help="start spread about the prediction (object: on theta and phi; forward: about the camera "
                             "axes; default: nerfloc_core.track.MotionModel's)")
    parser.add_argument("--motion-translation", type=float, default=None,
                        help="start spread about the prediction (object: on the radius; forward: world translation; "
                             "default: nerfloc_core.track.MotionModel's)")
    parser.add_argument("--no-velocity", action="store_true",
                        help="predict the previous estimate (no constant velocity)")
    parser.add_argument("--json", default=None, help="write the per-frame results here")
    parser.add_argument("--figure", default=None, help="save a PNG: trajectory (top view) and error per frame")
    add_flags(parser)
    config_flags(parser, "TrialConfig", skip=("replicate", "query_view"), aliases=TRIAL_ALIASES)  # the frames set them
    return parser


def train() -> argparse.ArgumentParser:
    parser = command_parser("train", "Train a grid field on a dataset; rerun with the same --out to resume.")
    data_flags(parser)
    parser.add_argument("--dataset", required=True, help="scene name, e.g. lego, fern, procedural")
    parser.add_argument("--out", required=True, help="output directory (rerun with it to resume)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's choice)")
    config_flags(parser, "TrainConfig")
    return parser


def render() -> argparse.ArgumentParser:
    parser = command_parser("render", "Render a dataset view, or a given pose, from a field checkpoint to a PNG, "
                                      "with its PSNR against the view.")
    parser.add_argument("--checkpoint", required=True, help="field.pt, or a nerf-pytorch .tar")
    parser.add_argument("--network", default="coarse", choices=["coarse", "fine"], help="network of a .tar")
    data_flags(parser)
    parser.add_argument("--dataset", required=True, help="scene name: lego, fern, procedural, ... (its camera)")
    parser.add_argument("--split", default="test", help="split of --view")
    view = parser.add_mutually_exclusive_group(required=True)
    view.add_argument("--view", type=int, help="index of the view in the split")
    view.add_argument("--pose", nargs="+", help="16 numbers (row-major 4x4 camera-to-world) or a JSON file "
                                                "(a 4x4 list, or a dict with transform_matrix)")
    parser.add_argument("--n-pts", "--pts", dest="n_pts", type=int, default=64, help="samples per ray (N_pts)")
    parser.add_argument("--device", default="cpu", help="torch device to render on")
    parser.add_argument("--out", required=True, help="PNG to write")
    return parser


def likelihood_study() -> argparse.ArgumentParser:
    parser = command_parser("likelihood-study", "The paper's likelihood figure: each sampler's likelihood as the "
                                                "pose turns away from a test view's; likelihood.csv and .png.")
    data_flags(parser)
    parser.add_argument("--dataset", default="procedural", help="scene name: lego, fern, procedural, ...")
    field_flags(parser)
    parser.add_argument("--view", type=int, default=0, help="index into the test split")
    parser.add_argument("--width", type=int, default=100, help="test images resized to this width")
    parser.add_argument("--n-pixels", "--pixels", dest="n_pixels", type=int, default=1000,
                        help="pixels of each sampler's draw")
    parser.add_argument("--n-pts", "--pts", dest="n_pts", type=int, default=32, help="samples per ray (N_pts)")
    parser.add_argument("--samplers", nargs="+", default=None, metavar="SAMPLER",
                        help="the samplers compared (default: every one in nerfloc_core.localise.samplers.SAMPLERS)")
    parser.add_argument("--axes", nargs="+", default=["x"], choices=AXES, help="camera axes turned about")
    parser.add_argument("--max-angle", type=float, default=40.0, help="turns from -this to +this, degrees")
    parser.add_argument("--step", type=float, default=1.0, help="degrees between turns")
    parser.add_argument("--sigma-e", type=float, default=2.0, help="the likelihood's scale: w = exp(-e_ave / sigma_e)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the samplers' draws")
    parser.add_argument("--out", default="out/likelihood", help="folder for likelihood.csv and likelihood.png")
    return parser
