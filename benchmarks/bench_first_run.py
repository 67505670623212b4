"""A first run's one-off cost against its work: the quickstart grid's procedural render (the test
views its trials localise, rendered on first use as a launch's workers do) against the
quickstart's trials themselves, both in this process on one thread, measured in one run.

    python benchmarks/bench_first_run.py [--grid experiments/quickstart.yaml] [--threads 1]

Prints the render seconds, the trials' seconds and their ratio, with the CPU and the render path
(the native kernel's ISA, NERFLOC_NATIVE_MARCH) so that an AVX2 build can be measured beside the
default one (torch's AVX2 kernels too):
    ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 NERFLOC_NATIVE_MARCH=x86-64-v3 NERFLOC_CPU_HIDE=amx,avx512 \
        python benchmarks/bench_first_run.py
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import torch

from nerfloc_core.datasets.procedural import exact_field, lazy_rendering
from nerfloc_core.localise import resolve_query_view, run_trial
from orchestrator.grid import expand, load_grid

REPO = Path(__file__).resolve().parents[1]


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", default=str(REPO / "experiments" / "quickstart.yaml"))
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    trials = [t for t in expand(load_grid(Path(args.grid))) if t.dataset.format == "procedural"]
    options = dict(trials[0].dataset.options)
    with tempfile.TemporaryDirectory() as folder:
        dataset = lazy_rendering(folder, **options)
        field = exact_field(dataset)
        configs = [t.config for t in trials]
        views = sorted({resolve_query_view(c, dataset) for c in configs})
        started = time.perf_counter()
        for view in views:
            dataset.images["test"][view]
        render_s = time.perf_counter() - started
        started = time.perf_counter()
        for config in configs:
            run_trial(config, field, dataset)
        trials_s = time.perf_counter() - started
    print(f"CPU: {cpu_model()}; torch {torch.__version__} ({torch.backends.cpu.get_cpu_capability()} kernels), "
          f"{args.threads} thread(s); NERFLOC_NATIVE_MARCH="
          f"{os.environ.get('NERFLOC_NATIVE_MARCH', 'native')}, NERFLOC_CPU_HIDE={os.environ.get('NERFLOC_CPU_HIDE', '')}")
    print(f"grid {Path(args.grid).name}: {len(views)} test views rendered in {render_s:.1f} s; "
          f"{len(configs)} trials in {trials_s:.1f} s; render / trials = {render_s / trials_s:.2f}")


if __name__ == "__main__":
    main()
