"""The native kernel alone: one paper-setting trial's calls of ``grid_render.c`` replayed through
several builds of it, alternating in one process, and where its time goes.

    python benchmarks/bench_kernel.py --data-root ../shared/datasets --dataset fern \\
        --checkpoint models/fern-<key>/field.pt [--source /tmp/before.c ...] [--breakdown] [--rounds 7]
    git show f5157da:nerfloc_core/render/native/grid_render.c > /tmp/before.c   # an earlier kernel

It runs the trial once (MSERrand, seed 0, Table 2's 45 poses x 100 px x 16 pts x 20 iterations,
pixel mode, unless set) and keeps every call the trial makes of the kernel: its rays, depths and
direction terms, the field's table and MLP. Then, each round, every build renders all of those
calls in turn, and the trial's thread CPU time per build is recorded. It prints, per build, the
fastest and the median round and nanoseconds per forward pass, the largest colour difference from
the first build and whether the evaluated samples agree. Builds use the project's compiler flags
(``nerfloc_core.render.native.flags``, ``$NERFLOC_NATIVE_MARCH`` included): the current kernel,
each ``--source``, and with ``--breakdown`` two variants of the current one made by editing its
text, which are not the kernel's numbers but show where the time goes:
- "table in L1": every lookup reads rows of the table's first 4 KiB (always cached), so the
  difference from the kernel is what the table's cache misses cost;
- "no colour": hits get no colour MLP, so the difference is the MLP's time.
"""

from __future__ import annotations

import argparse
import ctypes
import inspect
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE))

from nerfloc_core.fields.io import load_field  # noqa: E402
from nerfloc_core.localise import TrialConfig, load_trial_dataset, run_trial  # noqa: E402
from nerfloc_core.render import native  # noqa: E402
from nerfloc_core.render.native import grid_render  # noqa: E402

SOURCE = HERE / "nerfloc_core" / "render" / "native" / "grid_render.c"
ROW_ADDRESS = "const float *row = f->table + (cell->row + (dz * ny + dy) * nx + dx) * ROW;"
ROW_IN_L1 = "const float *row = f->table + ((cell->row & 31) + (dz * 2 + dy) * 2 + dx) * ROW;"
COLOUR_PASS = "for (int64_t start = 0; start < m; start += PAIR * BLOCK) colour_hits(f, hits, start, m, ray_terms);"


def captured_calls(args) -> list[tuple]:
    """The arguments of every kernel call of one trial (grid_render.render_rays' own). The kernel is
    on (no calibration runs, whose calls would be kept too)."""
    os.environ[native.NATIVE_ENV] = "on"
    dataset = load_trial_dataset(args.dataset, data_root=args.data_root)
    field = load_field(args.checkpoint, device="cpu")[0]
    calls, render_rays = [], grid_render.render_rays

    def keep(table, *rest, function=None):  # the field's table as it is, the rest of the call copied
        calls.append((table, *(t.clone() if isinstance(t, torch.Tensor) else t for t in rest)))
        return render_rays(table, *rest, function=function)

    grid_render.render_rays = keep
    try:
        config = TrialConfig(dataset=args.dataset, sampler=args.sampler, mode="pixel", n_poses=args.poses,
                             n_pixels=args.pixels, n_pts=args.pts, seed=args.seed)
        run_trial(config, field, dataset)
    finally:
        grid_render.render_rays = render_rays
    if not calls:
        raise SystemExit("the trial made no native kernel call: is the kernel on (NERFLOC_NATIVE) and the field a grid?")
    return calls


def built(source_text: str, folder: Path, name: str):
    """render_rays of ``source_text`` built as the project builds it (``$CC``, its flags), typed by the binding."""
    source, library = folder / f"{name}.c", folder / f"{name}.so"
    source.write_text(source_text)
    subprocess.run([os.environ.get("CC", "cc"), *native.flags(), str(source), "-o", str(library), "-lm"], check=True)
    return grid_render.typed(ctypes.CDLL(str(library)).render_rays)


def variant(text: str, old: str, new: str) -> str:
    if old not in text:
        raise SystemExit(f"grid_render.c no longer has the line this variant edits: {old}")
    return text.replace(old, new)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data-root", required=True)
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--source", nargs="*", default=[], help="other grid_render.c files to build and time")
    parser.add_argument("--breakdown", action="store_true", help="also the 'table in L1' and 'no colour' variants")
    parser.add_argument("--sampler", default="MSERrand")
    parser.add_argument("--poses", type=int, default=45)
    parser.add_argument("--pixels", type=int, default=100)
    parser.add_argument("--pts", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(1)
    calls = captured_calls(args)
    current = SOURCE.read_text()
    texts = {"current": current} | {path: Path(path).read_text() for path in args.source}
    if args.breakdown:
        texts["current, table in L1"] = variant(current, ROW_ADDRESS, ROW_IN_L1)
        texts["current, no colour"] = variant(current, COLOUR_PASS, "")
    with tempfile.TemporaryDirectory() as folder:
        functions = {name: built(text, Path(folder), f"build{i}") for i, (name, text) in enumerate(texts.items())}
        render = {name: lambda f=function: [grid_render.render_rays(*call, function=f) for call in calls]
                  for name, function in functions.items()}
        first = render["current"]()
        seconds = {name: [] for name in render}
        for _ in range(args.rounds):
            for name, run in render.items():
                start = time.thread_time()
                run()
                seconds[name].append(time.thread_time() - start)
        signature = inspect.signature(grid_render.render_rays)
        points = sum(signature.bind(*call).arguments["depths"].numel() for call in calls)
        print(f"{args.dataset}: {len(calls)} kernel calls, {points / 1e6:.2f} M forward passes a trial; "
              f"{args.rounds} rounds, one thread's CPU time; -march={native.march()}")
        print("| build | fastest ms | median ms | ns a forward pass | largest colour difference | evaluated equal |")
        print("|---|---|---|---|---|---|")
        for name, run in render.items():
            out = run()
            difference = max(float((a[0] - b[0]).abs().max()) for a, b in zip(out, first))
            equal = all(torch.equal(a[1], b[1]) for a, b in zip(out, first))
            fastest = min(seconds[name])
            print(f"| {name} | {fastest * 1e3:.1f} | {statistics.median(seconds[name]) * 1e3:.1f} | "
                  f"{fastest / points * 1e9:.0f} | {difference:.1e} | {equal} |")


if __name__ == "__main__":
    main()
