"""``nerfloc likelihood-study`` (``python -m nerfloc_core.likelihood_study``): the paper's likelihood figure.

    nerfloc likelihood-study --dataset procedural --field procedural --out out/likelihood

writes ``likelihood.csv`` and ``likelihood.png`` (:mod:`nerfloc_core.likelihood_study`) and prints
each sampler's error at a few angles.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nerfloc_core.cli import parsers
from nerfloc_core.cli.localise import load_trial_field
from nerfloc_core.datasets import dataset_format
from nerfloc_core.likelihood_study import at_width, error_at, likelihood_curves, plot, write_csv
from nerfloc_core.localise import QUERY_SPLIT, load_trial_dataset
from nerfloc_core.localise.samplers import SAMPLERS

REPORT_ANGLES = (0, 2, 5, 10, 20, 40)  # degrees at which the printed summary gives each sampler's error


def main(argv=None) -> Path:
    args = parsers.likelihood_study().parse_args(argv)
    args.samplers = args.samplers or sorted(SAMPLERS, key=str.lower)
    unknown = [s for s in args.samplers if s not in SAMPLERS]
    if unknown:
        raise SystemExit(f"unknown samplers {unknown}; known: {sorted(SAMPLERS)}")
    if args.field is None and args.checkpoint is None and args.dataset.startswith("procedural"):
        args.field = "procedural"
    options = dict(resolution=args.width) if dataset_format(args.dataset, args.format) == "procedural" else {}
    dataset = at_width(load_trial_dataset(args.dataset, args.format, args.data_root, **options), args.width)
    if not 0 <= args.view < dataset.split(QUERY_SPLIT)[0].shape[0]:
        raise SystemExit(f"--view {args.view} is outside the {QUERY_SPLIT} split")
    field = load_trial_field(args, dataset, args.device)[0]
    angles = np.arange(-args.max_angle, args.max_angle + 0.5 * args.step, args.step)
    rows, pixels = likelihood_curves(field, dataset, args.view, args.samplers, args.n_pixels, args.n_pts, angles,
                                     args.axes, args.sigma_e, seed=args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out / "likelihood.csv")
    plot(rows, dataset.split(QUERY_SPLIT)[0][args.view].numpy(), pixels, out / "likelihood.png")
    print(f"error e_ave about the {args.axes[0]} axis, at 0 deg and averaged over +-angle:")
    for sampler in args.samplers:
        curve = [r for r in rows if r["sampler"] == sampler and r["axis"] == args.axes[0]]
        angles = {abs(r["angle_deg"]) for r in curve}
        errors = "  ".join(f"{angle:g}: {error_at(curve, angle):6.2f}" for angle in REPORT_ANGLES if angle in angles)
        print(f"{sampler:>9} ({curve[0]['n_pixels']} px)  {errors}")
    print(f"wrote {out / 'likelihood.csv'} and {out / 'likelihood.png'}")
    return out
