"""Seconds per paper-setting trial on the native render path and on the torch path, alternating in
one process per build, for the native build (``-march=native``) and an AVX2 build
(``-march=x86-64-v3``), and which path ``NERFLOC_NATIVE=auto`` picks on each.

    python benchmarks/bench_paths.py --data-root ../shared/datasets [--datasets lego fern] [--rounds 5]
    git show e66597e:nerfloc_core/native/grid_render.c > /tmp/before.c   # an earlier kernel, same binding
    python benchmarks/bench_paths.py --data-root ../shared/datasets --source /tmp/before.c

The fields are grid fields of the trained lego and fern fields' sizes (12 features, 32 hidden
units; lego 160 vertices along the box's longest side with the object in a tenth of the box,
fern 128 with density everywhere, as forward-facing scenes have), with random values, so that no
training is needed; the trials run on the real datasets' cameras and images (Table 2's setting:
45 poses x 100 px x 16 pts x 20 iterations, MSERrand, seed 0). In the x86-64-v3 build's process
torch, oneDNN and MKL are held to AVX2 as well (ISA_ENV), as on an AVX2 CPU. Times are the trial thread's CPU
time on one thread (median over rounds); ratio = torch / native (above 1: native faster). Final
errors of the two paths are compared (they must agree).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
# what the torch path may use on each build's CPU: an AVX2 CPU's torch runs ATen's AVX2 kernels,
# oneDNN and MKL without AVX-512 (on an AVX-512 CPU they would otherwise use it)
ISA_ENV = {"x86-64-v3": {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2",
                         "NERFLOC_CPU_HIDE": "avx512,amx"}}
BOXES = {"lego": ([-0.7, -1.2, -0.4], [0.7, 1.2, 1.1], 160, 0.1), "fern": ([-1.2, -1.2, -1.0], [1.2, 1.2, 1.0], 128, 1.0)}


def random_field(dataset: str, seed: int = 0):
    """A GridField of ``dataset``'s trained size with random values: density above zero in the
    central ``fill`` of the box's volume (empty outside, for the occupancy grid to skip)."""
    import torch

    from nerfloc_core.fields.grid import GridField
    from nerfloc_core.train import stage_resolution

    low, high, longest, fill = BOXES[dataset]
    field = GridField(low, high, stage_resolution(low, high, longest))
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        density = torch.randn(field.density.shape, generator=generator) * 3.0 - 4.0  # about half the samples hit
        if fill < 1.0:
            z, y, x = (torch.linspace(-1, 1, n) for n in field.density.shape[2:])
            radius = (x[None, None, :] ** 2 + y[None, :, None] ** 2 + z[:, None, None] ** 2).sqrt()
            inside = radius < (fill * 6 / 3.14159) ** (1 / 3)  # a ball of that share of the cube [-1, 1]^3
            density = torch.where(inside, density, torch.full_like(density, -30.0))
        field.density.copy_(density)
        field.features.copy_(torch.randn(field.features.shape, generator=generator))
        for layer in (field.colour_mlp[0], field.colour_mlp[2], field.colour_mlp[4]):
            layer.weight.copy_(torch.randn(layer.weight.shape, generator=generator) * 0.3)
    return field


def measure_build(args) -> dict:
    """In this process (one build): per dataset, native and torch trials alternating."""
    import torch

    from nerfloc_core.render import backend, native
    from nerfloc_core.localise import TrialConfig, load_trial_dataset, run_trial
    from nerfloc_core.render.native import grid_render

    torch.set_num_threads(1)
    if args.source:  # another version of the kernel, built and cached as its own
        native.SOURCE_DIR = Path(tempfile.mkdtemp())
        shutil.copy(args.source, native.SOURCE_DIR / "grid_render.c")
    out = {"march": native.march(), "loaded": grid_render.loaded() is not None,
           "torch_isa": torch.backends.cpu.get_cpu_capability()}
    if out["loaded"]:
        out["calibration"] = native.measured_choice("grid_render", backend.measure)
    for name in args.datasets:
        dataset = load_trial_dataset(name, data_root=args.data_root)
        field = random_field(name)
        config = TrialConfig(dataset=name, sampler="MSERrand", mode="pixel", n_poses=45, n_pixels=100, n_pts=16,
                             seed=0)
        seconds, errors = {"native": [], "torch": []}, {}
        with torch.no_grad():
            for round_ in range(args.rounds + 1):  # round 0 warms both up
                for path, setting in (("native", "on"), ("torch", "off")):
                    os.environ[native.NATIVE_ENV] = setting
                    start = time.thread_time()
                    result = run_trial(config, field, dataset)
                    if round_:
                        seconds[path].append(time.thread_time() - start)
                    errors[path] = result.error_pct
        out[name] = {"native_s": statistics.median(seconds["native"]), "torch_s": statistics.median(seconds["torch"]),
                     "error_difference": abs(errors["native"] - errors["torch"]), "rounds": seconds}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-root", default=os.environ.get("NERFLOC_DATA_ROOT", str(HERE.parent / "shared" / "datasets")))
    parser.add_argument("--datasets", nargs="+", default=["lego", "fern"], choices=sorted(BOXES))
    parser.add_argument("--marches", nargs="+", default=["native", "x86-64-v3"])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--source", help="another grid_render.c to build instead (e.g. an earlier commit's, from git show)")
    parser.add_argument("--one-build", action="store_true", help=argparse.SUPPRESS)  # the child process
    args = parser.parse_args(argv)
    if args.one_build:
        print("RESULT" + json.dumps(measure_build(args)))
        return 0
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), "?")
    print(f"CPU: {cpu}; {args.rounds} rounds, CPU seconds per trial (median), ratio = torch / native")
    print("| build | dataset | native s | torch s | ratio | auto picks (calibration native / torch ms) | final error diff |")
    print("|---|---|---|---|---|---|---|")
    for march in args.marches:
        env = {**os.environ, "PYTHONPATH": str(HERE), "OMP_NUM_THREADS": "1", "NERFLOC_NATIVE_MARCH": march,
               "NERFLOC_COMPILE": "never", **ISA_ENV.get(march, {})}
        child = [sys.executable, __file__, "--one-build", "--data-root", args.data_root, "--rounds", str(args.rounds),
                 "--datasets", *args.datasets, *(["--source", args.source] if args.source else [])]
        done = subprocess.run(child, env=env, capture_output=True, text=True)
        line = next((line for line in done.stdout.splitlines() if line.startswith("RESULT")), None)
        if line is None:
            print(f"| {march} | failed: {done.stderr.strip()[-500:]} |")
            continue
        result = json.loads(line[len("RESULT"):])
        calibration = result.get("calibration")
        picks = ("native" if calibration["native"] else "torch") + \
            f" ({1e3 * calibration['native_seconds']:.1f} / {1e3 * calibration['torch_seconds']:.1f})" \
            if calibration else "torch (no kernel)"
        for name in args.datasets:
            row = result[name]
            print(f"| {march} (torch: {result['torch_isa']}) | {name} | {row['native_s']:.3f} | {row['torch_s']:.3f} | "
                  f"{row['torch_s'] / row['native_s']:.2f}x | {picks} | {row['error_difference']:.2g} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
