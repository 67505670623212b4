"""How far the starting particles lie from the query pose (per spread, on forward-facing scenes).

Algorithm 1 on a forward-facing scene starts from training poses perturbed by ``init_rotation_deg``
and ``init_translation`` (TrialConfig); on an object scene from the spherical range of the training
poses. This draws the starting particles of many trials (every test view x seeds; for each spread
on a forward-facing scene) and prints their error distribution (Section 5.1 metrics, one particle
at a time), no rendering needed:

    python benchmarks/initial_spread.py --data-root ../shared/datasets --dataset fern \\
        [--spreads 5:0.1 10:0.2 15:0.3 20:0.4 30:0.6] [--seeds 20] [--poses 45]

Since pick-and-perturb keeps its best poses, a sampler whose likelihood tells it nothing ends near
the start: the starting distribution bounds how far the samplers' final errors can spread.
"""

from __future__ import annotations

import argparse

import numpy as np

from nerfloc_core.localise import QUERY_SPLIT, TrialConfig, load_trial_dataset, particle_search, trial_generators
from nerfloc_core.localise.metrics import pose_errors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data-root", default=None)
    parser.add_argument("--dataset", default="fern")
    parser.add_argument("--spreads", nargs="+", default=["5:0.1", "10:0.2", "15:0.3", "20:0.4", "30:0.6"],
                        help="rotation_deg:translation pairs")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--poses", type=int, default=45)
    args = parser.parse_args()
    dataset = load_trial_dataset(args.dataset, data_root=args.data_root)
    truths = dataset.split(QUERY_SPLIT)[1].double().numpy()
    spreads = args.spreads if dataset.kind == "forward" else ["0:0"]  # object scenes: the spherical range
    print(f"{args.dataset}: {len(truths)} test views x {args.seeds} seeds x {args.poses} starting particles; "
          f"error % of max distance {dataset.max_distance:g} (point [1,1,1]), TE %, rotation in degrees (geodesic)")
    print(f"{'spread':>15} | {'error mean':>10} {'median':>7} {'p90':>7} | {'TE mean':>8} | {'rot mean':>9} {'p90':>6}")
    for spread in spreads:
        rotation, translation = (float(v) for v in spread.split(":"))
        errors = []
        for seed in range(args.seeds):
            config = TrialConfig(dataset=args.dataset, n_poses=args.poses, seed=seed, init_rotation_deg=rotation,
                                 init_translation=translation)
            search = particle_search(config, dataset)
            particles = search.to_poses(search.initial(trial_generators(config)[2]))
            for truth in truths:
                errors += [pose_errors(truth, particle[None], dataset.max_distance) for particle in particles]
        error = np.array([e.error_pct for e in errors])
        te = np.array([e.translation_error_pct for e in errors])
        degrees = np.array([e.rotation_error_deg for e in errors])
        label = f"{rotation:>5.0f} deg/{translation:<4}" if dataset.kind == "forward" else "spherical range"
        print(f"{label:>15} | {error.mean():10.1f} {np.median(error):7.1f} "
              f"{np.percentile(error, 90):7.1f} | {te.mean():8.1f} | {degrees.mean():9.1f} {np.percentile(degrees, 90):6.1f}")


if __name__ == "__main__":
    main()
