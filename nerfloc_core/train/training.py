"""Train a :class:`~nerfloc_core.fields.grid.GridField` on a dataset's train split.

Training marches each ray through the field's box at a fixed spacing (``step_voxels`` voxels,
jittered), evaluates colour only where a sample carries weight, and composites with the same
quadrature as :mod:`nerfloc_core.render.renderer` (:func:`nerfloc_core.render.marching.render_marched`). The
grids start coarse and are resampled to finer resolutions as training progresses; the first
resampling also shrinks the box to the occupied region (:meth:`GridField.occupied_box`). Progress
is the fraction of ``steps`` done, or of ``minutes`` of training time.

CLI (:mod:`nerfloc_core.cli.train`): ``python -m nerfloc_core.train --data-root DIR --dataset lego --out DIR
[--minutes 10] [--seed 0]``.
The out dir receives ``field.pt`` and ``field.json`` (see :mod:`nerfloc_core.fields.io`),
``curve.png`` (test PSNR against training time) and ``train_state.pt``, from which a rerun with the
same out dir resumes.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from nerfloc_core.fields.grid import GridField
from nerfloc_core.fields.io import save_field
from nerfloc_core.files import atomic_path
from nerfloc_core.localise.metrics import psnr
from nerfloc_core.render.marching import render_marched
from nerfloc_core.render.rays import Rays, camera_rays, project_points
from nerfloc_core.render.renderer import render_image
from nerfloc_core.scene import Camera, SceneDataset
from nerfloc_core.train.config import CLOCKS, TrainConfig, training_settings

STATE_FILE = "train_state.pt"


@torch.no_grad()
def marched_test_psnr(field: GridField, dataset: SceneDataset, config: TrainConfig, views: int | None = None,
                      chunk_rays: int = 8192) -> float:
    """Mean PSNR over test views rendered by marching (the training sampler, no jitter)."""
    images, poses = dataset.split("test")
    scores = []
    for image, pose in list(zip(images, poses))[:views]:
        rays = camera_rays(dataset.camera, pose[None])
        rgb = torch.cat([render_marched(field, dataset.camera, rays[i:i + chunk_rays], config.step_voxels,
                                        config.weight_threshold) for i in range(0, len(rays), chunk_rays)])
        scores.append(psnr(rgb, image.reshape(-1, 3)))
    return sum(scores) / len(scores)


@torch.no_grad()
def renderer_test_psnr(field: GridField, dataset: SceneDataset, n_pts: int, views: int | None = None) -> float:
    """Mean PSNR over test views rendered by :func:`nerfloc_core.render.renderer.render_image`."""
    images, poses = dataset.split("test")
    pairs = list(zip(images, poses))[:views]
    return sum(psnr(render_image(field, dataset.camera, pose, n_pts), image) for image, pose in pairs) / len(pairs)


def initial_box(dataset: SceneDataset, rays: Rays, config: TrainConfig) -> tuple[list[float], list[float]]:
    """Object scenes: the cube [-object_bound, object_bound]^3. NDC scenes: the box around the train
    rays between near and far."""
    if not dataset.camera.ndc:
        return [-config.object_bound] * 3, [config.object_bound] * 3
    ends = torch.cat([rays.origins + t * rays.directions for t in (dataset.camera.near, dataset.camera.far)])
    low, high = ends.amin(0), ends.amax(0)
    pad = 1e-3 * (high - low)  # so that samples at exactly near and far fall inside the box
    return (low - pad).tolist(), (high + pad).tolist()


def stage_resolution(box_min, box_max, longest: int) -> list[int]:
    """Vertices per axis giving cubic voxels with ``longest`` vertices along the longest side."""
    extent = torch.as_tensor(box_max) - torch.as_tensor(box_min)
    voxel = float(extent.max()) / (longest - 1)
    return [max(2, int(round(float(e) / voxel)) + 1) for e in extent]


def make_optimizer(field: GridField, config: TrainConfig) -> torch.optim.Optimizer:
    return torch.optim.Adam([
        {"params": [field.density, field.features], "lr": config.lr_grid, "base_lr": config.lr_grid},
        {"params": list(field.colour_mlp.parameters()), "lr": config.lr_mlp, "base_lr": config.lr_mlp},
    ], betas=(0.9, 0.99), fused=True)


def set_learning_rate(optimizer: torch.optim.Optimizer, config: TrainConfig, progress: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = group["base_lr"] * config.lr_final_factor ** min(progress, 1.0)


def stage_at(config: TrainConfig, progress: float) -> int:
    return max(i for i, start in enumerate(config.stage_starts) if progress >= start)


def as_json(value):
    return json.loads(json.dumps(value))


@dataclass
class TrainState:
    """Everything needed to continue a run exactly where it stopped."""

    field: GridField
    optimizer: torch.optim.Optimizer
    generator: torch.Generator
    step: int = 0
    seconds: float = 0.0  # training time so far on the config's clock (excludes the PSNR-curve evaluations)
    wall_seconds: float = 0.0  # the same in wall seconds
    stage: int = 0
    curve: list = field(default_factory=list)  # [{"seconds", "step", "psnr"}]

    def save(self, path: Path, config: TrainConfig) -> None:
        with atomic_path(path) as tmp:
            torch.save({"config": config.model_dump(), "field_config": self.field.config(),
                        "field_state": self.field.state_dict(), "optimizer": self.optimizer.state_dict(),
                        "generator": self.generator.get_state(), "step": self.step, "seconds": self.seconds,
                        "wall_seconds": self.wall_seconds, "stage": self.stage, "curve": self.curve}, tmp)

    @classmethod
    def load(cls, path: Path, config: TrainConfig) -> "TrainState":
        saved = torch.load(path, weights_only=True)
        if as_json(training_settings(saved["config"])) != as_json(training_settings(config.model_dump())):
            raise ValueError(f"{path} was written by a run with a different TrainConfig; use another out dir")
        field = GridField(**saved["field_config"])
        field.load_state_dict(saved["field_state"])
        optimizer = make_optimizer(field, config)
        optimizer.load_state_dict(saved["optimizer"])
        generator = torch.Generator()
        generator.set_state(saved["generator"])
        return cls(field, optimizer, generator, saved["step"], saved["seconds"], saved["wall_seconds"], saved["stage"],
                   saved["curve"])


def initial_field(box_min, box_max, config: TrainConfig) -> GridField:
    """The stage-0 grid on a box; densities in units of its voxel, starting at alpha 0.01 per voxel."""
    resolution = stage_resolution(box_min, box_max, config.resolutions[0])
    voxel = (box_max[0] - box_min[0]) / (resolution[0] - 1)
    return GridField(box_min, box_max, resolution, n_features=config.n_features, hidden=config.hidden,
                     density_scale=1.0 / voxel, sigma_init=-math.log(0.99) / voxel)


def new_state(dataset: SceneDataset, rays: Rays, config: TrainConfig) -> TrainState:
    """A fresh run: with carving, the box is first shrunk to what no train view sees as background."""
    torch.manual_seed(config.seed)
    field = initial_field(*initial_box(dataset, rays, config), config)
    if config.carve_background and dataset.camera.white_background:
        carve(field, dataset)
        field = initial_field(*field.occupied_box(config.occupied_alpha, config.shrink_margin), config)
        carve(field, dataset)
    return TrainState(field, make_optimizer(field, config), torch.Generator().manual_seed(config.seed))


@torch.no_grad()
def carve(field: GridField, dataset: SceneDataset, background: float = 0.999, dilate: int = 1) -> None:
    """Space carving: make empty every vertex that some train view sees at a pure-background pixel
    (all channels >= ``background``), then grow what is left by ``dilate`` voxels."""
    images, poses = dataset.split("train")
    is_background = (images >= background).all(dim=-1).reshape(images.shape[0], -1)  # (n_views, H * W)
    vertices = field.vertex_positions().reshape(-1, 3)
    empty = torch.zeros(vertices.shape[0], dtype=torch.bool)
    for background_pixels, pose in zip(is_background, poses):
        pixels, seen = project_points(dataset.camera, pose, vertices)
        empty |= seen & background_pixels[pixels[:, 0] * dataset.camera.width + pixels[:, 1]]
    solid = (~empty).reshape(1, 1, *field.density.shape[2:]).float()
    solid = torch.nn.functional.max_pool3d(solid, 2 * dilate + 1, stride=1, padding=dilate)[0, 0] > 0
    field.density[0, 0][~solid] = -30.0  # in place on the parameter, so its version (and GridField's caches) follow


def enter_stage(state: TrainState, config: TrainConfig, stage: int) -> None:
    """Resample the field to the stage's resolution (the first resampling shrinks the box)."""
    box_min, box_max = (state.field.occupied_box(config.occupied_alpha, config.shrink_margin) if state.stage == 0
                        else (state.field.bbox_min.tolist(), state.field.bbox_max.tolist()))
    resolution = stage_resolution(box_min, box_max, config.resolutions[stage])
    state.field = state.field.resampled(box_min, box_max, resolution)
    state.optimizer = make_optimizer(state.field, config)
    state.stage = stage


def train_step(state: TrainState, rays: Rays, camera: Camera, config: TrainConfig) -> tuple[float, float]:
    """One Adam step on a random batch of rays; returns (loss, batch PSNR)."""
    index = torch.randint(len(rays), (config.batch_rays,), generator=state.generator)
    jitter = torch.rand(config.batch_rays, generator=state.generator)
    batch = rays[index]
    colour = render_marched(state.field, camera, batch, config.step_voxels, config.weight_threshold, jitter)
    loss = torch.mean((colour - batch.colours) ** 2)
    state.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    state.optimizer.step()
    state.step += 1
    loss = loss.item()
    return loss, -10.0 * math.log10(max(loss, 1e-10))


def progress_of(state: TrainState, config: TrainConfig) -> float:
    return state.step / config.steps if config.steps > 0 else state.seconds / (60.0 * config.minutes)


@dataclass
class TrainSummary:
    out_dir: Path
    field_path: Path
    metadata: dict


@dataclass(frozen=True)
class TrainProgress:
    """Where a run stands after a step (what ``train_field`` passes to ``on_progress``)."""

    step: int
    fraction: float  # of the run's steps (or minutes) done, in [0, 1]
    wall_seconds: float  # training wall time so far, resumed runs included
    batch_psnr: float  # dB, on the last step's batch of rays
    test_psnr: float | None  # dB, the PSNR curve's last point (test subset); None before the first
    evaluated: str = ""  # during the final evaluation: "test view 3 of 25"


def train_field(dataset: SceneDataset, config: TrainConfig, out_dir: str | Path, progress_bar: bool = True,
                on_progress: Callable[[TrainProgress], None] | None = None) -> TrainSummary:
    """Train (or resume training, from ``out_dir/train_state.pt``) a grid field; evaluate; save.
    ``on_progress``, if given, is called after every step (the caller throttles what it reports)."""
    out_dir, camera = Path(out_dir), dataset.camera
    out_dir.mkdir(parents=True, exist_ok=True)
    state_path = out_dir / STATE_FILE
    images, poses = dataset.split("train")
    rays = camera_rays(camera, poses, images)
    state = TrainState.load(state_path, config) if state_path.exists() else new_state(dataset, rays, config)
    bar = step_bar(state, config, f"train {dataset.name}", progress_bar)
    last_eval, last_save = (state.curve[-1]["seconds"] if state.curve else 0.0), state.seconds
    while (progress := progress_of(state, config)) < 1.0:
        if stage_at(config, progress) != state.stage:
            enter_stage(state, config, stage_at(config, progress))
        set_learning_rate(state.optimizer, config, progress)
        loss, batch_psnr = timed_step(state, rays, camera, config)
        bar.update(1 if config.steps > 0 else int(state.seconds) - bar.n)
        bar.set_postfix(loss=f"{loss:.4f}", psnr=f"{batch_psnr:.2f}", res=max(state.field.resolution))
        if state.seconds - last_eval >= config.eval_every_s:
            last_eval = state.seconds
            bar.write(add_curve_point(state, dataset, config))
        if state.seconds - last_save >= config.checkpoint_every_s:
            last_save = state.seconds
            state.save(state_path, config)
        if on_progress:
            on_progress(TrainProgress(state.step, min(progress_of(state, config), 1.0), state.wall_seconds, batch_psnr,
                                      state.curve[-1]["psnr"] if state.curve else None))
    bar.close()
    state.save(state_path, config)
    return finish(state, dataset, config, out_dir, on_progress)


def step_bar(state: TrainState, config: TrainConfig, desc: str, enabled: bool) -> tqdm:
    """A bar over the run's steps, or over its seconds when it runs for ``minutes``."""
    by_steps = config.steps > 0
    return tqdm(total=config.steps if by_steps else int(60 * config.minutes),
                initial=state.step if by_steps else int(state.seconds), disable=not enabled,
                unit="step" if by_steps else "s", desc=desc)


def timed_step(state: TrainState, rays: Rays, camera: Camera, config: TrainConfig) -> tuple[float, float]:
    """:func:`train_step`, its time added to ``state.seconds`` (the config's clock) and ``state.wall_seconds``."""
    clock, started, wall_started = CLOCKS[config.clock], CLOCKS[config.clock](), time.perf_counter()
    loss, batch_psnr = train_step(state, rays, camera, config)
    state.seconds += clock() - started
    state.wall_seconds += time.perf_counter() - wall_started
    return loss, batch_psnr


def add_curve_point(state: TrainState, dataset: SceneDataset, config: TrainConfig) -> str:
    """Append the marched test PSNR on ``curve_views`` views to the PSNR curve; returns a line saying it."""
    psnr_now = marched_test_psnr(state.field, dataset, config, config.curve_views)
    state.curve.append({"seconds": round(state.seconds, 2), "wall_seconds": round(state.wall_seconds, 2),
                        "step": state.step, "psnr": psnr_now})
    return f"step {state.step} at {state.seconds:.0f} s: test PSNR {psnr_now:.2f} dB ({config.curve_views} views)"


def finish(state: TrainState, dataset: SceneDataset, config: TrainConfig, out_dir: Path,
           on_progress: Callable[[TrainProgress], None] | None = None) -> TrainSummary:
    """Final evaluation on the test views the budget allows (``TrainConfig.eval_fraction``), one
    view at a time with a progress report after each; write field.pt, field.json and curve.png."""
    started = time.perf_counter()
    field = state.field.eval()
    views = evaluated_views(len(dataset.split("test")[0][:config.test_views or None]), config, state.wall_seconds,
                            lambda view: view_psnrs(field, dataset, config, view), on_progress, state)
    test_psnr = {name: sum(v[name] for v in views) / len(views) for name in views[0]}
    metadata = {"dataset": dataset.name, "dataset_source": dataset.source, "field_type": field.field_type,
                "field_config": field.config(), "train_config": config.model_dump(), "steps": state.step,
                "train_seconds": round(state.seconds, 2),
                "train_clock": config.clock, "train_wall_seconds": round(state.wall_seconds, 2),
                "eval_seconds": round(time.perf_counter() - started, 2),
                "test_views": len(views), "test_psnr": test_psnr, "curve": state.curve}
    field_path = out_dir / "field.pt"
    save_field(field, field_path, metadata)
    plot_curve(state.curve, test_psnr, dataset.name, out_dir / "curve.png")
    return TrainSummary(out_dir, field_path, metadata)


def view_psnrs(field: GridField, dataset: SceneDataset, config: TrainConfig, view: int) -> dict[str, float]:
    """PSNR of one test view: marched, and rendered at each of ``config.eval_pts``."""
    one = SceneDataset(dataset.name, dataset.kind, dataset.camera, {"test": dataset.split("test")[0][view][None]},
                       {"test": dataset.split("test")[1][view][None]})
    return {f"marched_{config.step_voxels:g}_voxels": marched_test_psnr(field, one, config),
            **{f"n_pts_{n}": renderer_test_psnr(field, one, n) for n in config.eval_pts}}


def evaluated_views(n_views: int, config: TrainConfig, train_seconds: float, evaluate, on_progress=None,
                    state: TrainState | None = None, clock=time.perf_counter) -> list[dict[str, float]]:
    """``evaluate(view)`` for views 0, 1, ... of ``n_views``, stopping before one that would take
    the evaluation past ``config.eval_fraction`` of ``train_seconds`` at the mean time per view so
    far (at least one view); a ``TrainProgress`` to ``on_progress`` after each view."""
    started, results = clock(), []
    for view in range(n_views):
        spent = clock() - started
        if results and config.eval_fraction > 0 and spent + spent / len(results) > config.eval_fraction * train_seconds:
            break
        results.append(evaluate(view))
        if on_progress and state is not None:
            on_progress(TrainProgress(state.step, 1.0, state.wall_seconds, float("nan"),
                                      state.curve[-1]["psnr"] if state.curve else None,
                                      f"test view {view + 1} of {n_views}"))
    return results


def plot_curve(curve: list, test_psnr: dict, name: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot([c["seconds"] / 60 for c in curve], [c["psnr"] for c in curve], "o-", label="test subset (marched)")
    ax.set_xlabel("training time (min)")
    ax.set_ylabel("test PSNR (dB)")
    ax.set_title(f"{name}: final " + ", ".join(f"{k} {v:.2f}" for k, v in test_psnr.items()), fontsize=8)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
