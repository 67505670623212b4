"""Run a grid: ``python -m orchestrator.launch GRID.yaml [--dry-run] [--address HEAD] [--retry-failed]``.

Stages: validate the grid (exit 2 on a fault, before Ray starts); check the datasets exist (exit
3 naming the missing ones, unless ``--skip-missing``); lock the results location; skip trials
already done; start or join Ray; train missing fields; run the trials on worker actors while the
driver writes each result to Parquet and queues it for MLflow; summarise; aggregate.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from dataclasses import replace

from nerfloc_core.render import native
from nerfloc_core.logs import log as logger, setup
from orchestrator.cli import launch_parser
from orchestrator.estimate import (MAX_BUSY, busy_cores, calibration_device, calibration_trials, cost_from_calibration,
                                   estimate_lines)
from orchestrator.cluster import RAY_LOOPBACK_ENV, check_cluster_auth
from orchestrator.exits import EXIT_AGGREGATE_FAILED, EXIT_ALL_FAILED, EXIT_BAD_GRID, EXIT_MISSING_DATA, LaunchError
from orchestrator.grid import DatasetSpec, Grid, GridError, canonical_hash, train_settings
from orchestrator.plan import Plan, make_plan
from orchestrator.stopping import STOP_SIGNALS, STOPPING, catch_stop_signals


def parse_args(argv=None) -> argparse.Namespace:
    args = launch_parser().parse_args(argv)
    args.no_progress |= args.quiet  # -q: warnings and errors only, no progress bars either
    return args


def timing_field(grid: Grid, dataset: DatasetSpec):
    """A field with the compute cost of the dataset's (weights do not matter for timing), or None."""
    if grid.field.type == "exact":
        from nerfloc_core.datasets.procedural import ProceduralField

        return ProceduralField()
    if grid.field.type == "grid":
        from nerfloc_core.fields.grid import GridField
        from nerfloc_core.train import TrainConfig

        config = TrainConfig(**train_settings(grid, dataset))
        side = config.resolutions[-1]
        return GridField([-1.5] * 3, [1.5] * 3, [side] * 3, n_features=config.n_features, hidden=config.hidden)
    return None


def points_per_second(grid: Grid, dataset: DatasetSpec) -> float | None:
    """Field queries per second of one single-threaded worker with the dataset's field, measured
    now by rendering 4096 rays x 64 points (None when there is no field to time)."""
    import torch

    from nerfloc_core.render.compiling import steady_state
    from nerfloc_core.render.renderer import render_rays
    from nerfloc_core.scene import Camera

    field = timing_field(grid, dataset)
    if field is None:
        return None
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    camera = Camera(height=100, width=100, focal=100.0, near=2.0, far=6.0)
    origins = torch.tensor([[0.0, 0.0, 4.0]]).expand(4096, 3)
    directions = torch.nn.functional.normalize(torch.randn(4096, 3) * 0.1 + torch.tensor([0.0, 0.0, -1.0]), dim=-1)
    with torch.no_grad(), steady_state():  # the kernels a worker runs after its first trials
        render_rays(field, camera, origins, directions, 16)  # warm-up (and compile)
        start = time.perf_counter()
        render_rays(field, camera, origins, directions, 64)
        elapsed = time.perf_counter() - start
    torch.set_num_threads(threads)
    return 4096 * 64 / elapsed


def dry_run(plan: Plan, workers: int | None = None, skip_missing: bool = False, address: str | None = None) -> str:
    from orchestrator.fields_cache import cached_field_of, needs_training, scene_for
    from orchestrator.storage import ResultStore

    grid, trials = plan.grid, plan.trials
    total_fp = sum(t.forward_passes for t in trials)
    slots = workers or grid.resources.workers or max(1, min(int((os.cpu_count() or 1) / grid.resources.num_cpus),
                                                            os.cpu_count() or 1))
    device = calibration_device(grid.resources.num_gpus)
    beside = 0 if address or device != "cpu" else min(slots, os.cpu_count() or 1, MAX_BUSY + 1) - 1  # the other local workers a CPU calibration shares the CPU with
    store = ResultStore(plan.results)
    recorded = store.trials()  # one read: what a relaunch skips, and the finished trials the estimate fits
    done = set(recorded["trial_id"]) & {t.trial_id for t in trials} if len(recorded) else set()
    to_train = [d.name for d in grid.datasets if d.name not in plan.missing
                and needs_training(scene_for(grid, d, plan.data_root, plan.models))]
    fields = "no training (exact)" if grid.field.type == "exact" else \
        f"to train: {', '.join(to_train) or 'none'} (cache: {plan.models})"
    lines = [f"grid {grid.name}: {len(trials):,} trials",
             f"  datasets: {', '.join(d.name for d in grid.datasets)}; field: {grid.field.type}, {fields}",
             f"  forward passes: {total_fp:.3e} in total",
             f"  data root: {plan.data_root}",
             f"  missing datasets: {', '.join(plan.missing) if plan.missing else 'none'}",
             f"  results: {plan.results} ({len(done):,} trials already done)"]
    remaining = [t for t in trials if t.trial_id not in done and not (skip_missing and t.dataset.name in plan.missing)]
    finished = recorded[recorded["status"] == "ok"] if len(recorded) else recorded

    def calibrate(spec, dataset_trials):
        scene = scene_for(grid, spec, plan.data_root, plan.models)
        if spec.name in plan.missing:
            return None
        note = ""
        if needs_training(scene):  # time with another cached field of the scene, if there is one
            stand_in = cached_field_of(plan.models, spec.name, grid.field.type)
            if stand_in is None:
                return None
            scene = replace(scene, checkpoint=str(stand_in), train=None)
            note = f", with the cached field {stand_in.parent.name} (other training settings: this grid's is not trained yet)"
        from orchestrator.runner import load_scene_dataset, load_scene_field

        where = "one CPU thread" if device == "cpu" else device
        logger.info(f"dry run: timing {spec.name} (calibration trials, {where}, beside {beside} busy process(es)) ...")
        with busy_cores(beside, scene, calibration_trials(dataset_trials)):
            cost = cost_from_calibration(dataset_trials, load_scene_field(scene, device), load_scene_dataset(scene))
        if device != "cpu":
            note += f", on {device}"
        if beside:
            note += f", beside {beside} other process{'es' * (beside > 1)} running them (as the launch's other workers)"
        return replace(cost, source=cost.source + note)

    rates = {}  # per training settings: datasets with the same field time the same synthetic render

    def fallback_rate(spec):
        key = canonical_hash(train_settings(grid, spec))
        if key not in rates:
            rates[key] = points_per_second(grid, spec)
        return rates[key]

    lines += estimate_lines(grid, remaining, finished, slots, calibrate, fallback_rate)
    return "\n".join(lines)


def main(argv=None) -> int:
    """The launch, stopped cleanly by any stop signal: exit 128 + the signal's number."""
    previous = {number: signal.getsignal(number) for number in STOP_SIGNALS}
    catch_stop_signals()
    try:
        return launch(argv)
    except KeyboardInterrupt:  # a stop signal outside the trials (while planning, or while stopping)
        signum = STOPPING["signum"] or signal.SIGINT
        logger.warning(f"\nstopped ({signal.Signals(signum).name})")
        return 128 + signum
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        STOPPING.update(caught=False, signum=None, writing=False, deferred=None)


def launch(argv=None) -> int:
    args = parse_args(argv)
    setup(args)
    try:
        native.setting()  # refused here, not in every trial
    except ValueError as error:
        logger.error(f"error: {error}")
        return EXIT_BAD_GRID
    if not args.address:
        os.environ[RAY_LOOPBACK_ENV] = "0"  # before ray is imported: see start_ray
    try:
        plan = make_plan(args)
        if args.address and not args.dry_run:
            check_cluster_auth(args.allow_no_auth)
    except (GridError, LaunchError) as error:
        logger.error(f"error: {error}")
        return EXIT_BAD_GRID
    if args.dry_run:
        logger.info(dry_run(plan, args.workers, args.skip_missing, args.address))
        return 0
    if plan.missing and not args.skip_missing:
        logger.error(f"error: dataset(s) not found under the data root {plan.data_root}: {', '.join(plan.missing)} "
              "(set --data-root or $NERFLOC_DATA_ROOT, or pass --skip-missing to leave them out)")
        return EXIT_MISSING_DATA
    # imported here: Ray reads RAY_LOOPBACK_ENV (set above) when it is imported, and a dry run needs
    # neither Ray nor MLflow, which take seconds to import
    from orchestrator.launch_report import aggregate, report_to_mlflow
    from orchestrator.launch_run import launch_log, run
    from orchestrator.storage import ResultStore

    with launch_log(ResultStore(plan.results)):
        code = run(plan, args)
        if code in (0, EXIT_ALL_FAILED) and not args.no_aggregate:
            if not aggregate(plan.results, plan.grid.name):
                return code or EXIT_AGGREGATE_FAILED
            report_to_mlflow(plan, args)
        return code


if __name__ == "__main__":
    sys.exit(main())
