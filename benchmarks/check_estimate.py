"""The dry run's time estimate against the launch it estimates, on this machine, in one run.

    python benchmarks/check_estimate.py [benchmarks/estimate_check.yaml] --data-root ../shared/datasets [--workers 1]
        [--models DIR] [--set KEY=VALUE ...]

Runs ``orchestrator.launch GRID --dry-run`` on a fresh results location (so the estimate comes
from calibration trials run now by the launch's Ray workers, not from earlier results), then the
launch itself into it, and prints the estimated seconds, the launch's own time and their ratio, and
per dataset the estimated seconds of one worker beside the sum of its trials' measured seconds.
Needs the grid's fields trained (``--models``, default the grid's); the fields stage is not part of
the estimate. ``--set`` is passed to both commands (e.g. field settings that match a cached field).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from orchestrator.storage import ResultStore


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("grid", nargs="?", default=str(Path(__file__).with_name("estimate_check.yaml")))
    parser.add_argument("--data-root", required=True)
    parser.add_argument("--workers", default="1")
    parser.add_argument("--models", help="trained-field cache (default: the grid's results.models)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a grid override, repeatable")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        common = [sys.executable, "-m", "orchestrator.launch", args.grid, "--data-root", args.data_root,
                  "--workers", args.workers, "--results", str(Path(tmp) / "results"),
                  *(["--models", args.models] if args.models else []), *(f"--set={s}" for s in args.set)]
        dry = subprocess.run([*common, "--dry-run"], capture_output=True, text=True, check=True).stdout
        print(dry)
        estimate = float(re.search(r"estimate: [0-9.]+ h \(([0-9,]+) s\) on \d+ worker", dry).group(1).replace(",", ""))
        start = time.perf_counter()
        launch = subprocess.run([*common, "--no-progress", "--no-aggregate"], capture_output=True, text=True)
        wall = time.perf_counter() - start
        print(launch.stdout[-2000:])
        if launch.returncode != 0:
            print(launch.stderr[-4000:], file=sys.stderr)
            return launch.returncode
        trials = float(re.search(r"done in ([0-9.]+) s", launch.stdout).group(1))
        finished = ResultStore(str(Path(tmp) / "results")).trials()
    per_dataset = {name: (float(estimated.replace(",", "")), finished.loc[finished["dataset"] == name, "wall_seconds"].sum())
                   for name, estimated in re.findall(r"^    (\S+): .* h \(([0-9,]+) s\) of one worker", dry, re.M)}
    for name, (estimated, measured) in per_dataset.items():
        print(f"{name}: estimated {estimated:.0f} s of one worker, its trials took {measured:.0f} s "
              f"(ratio {estimated / measured:.2f})")
    print(f"estimate {estimate:.0f} s; launch 'done in' {trials:.0f} s (whole command {wall:.0f} s, with "
          f"Ray's start and the fields' loading); estimate / actual = {estimate / trials:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
