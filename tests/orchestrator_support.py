"""Helpers for the orchestrator tests: small grids, launches as subprocesses, process cleanup."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
# A small rendering of the procedural scene, so that tests spend their time on orchestration.
# One trained-field and rendered-scene cache for all the orchestrator tests of a session.
MODELS = tempfile.mkdtemp(prefix="nerfloc-test-models-")
SMALL_SCENE = {"name": "procedural", "format": "procedural", "options": {"resolution": 40, "n_train": 10, "n_test": 4,
                                                                "splits": ["test"]}}


def small_grid(tmp_path: Path, results: str, models: str = MODELS, **changes) -> Path:
    """The quickstart grid's axes (all samplers, both modes, its pose counts and seeds) on a
    small procedural scene with few iterations; written to tmp_path/grid.yaml."""
    grid = yaml.safe_load((REPO / "experiments" / "quickstart.yaml").read_text())
    grid.update(datasets=[SMALL_SCENE], iterations=4, n_pixels=[40], n_pts=[8],
                results={"dir": results, "models": models})
    grid.update(changes)
    path = tmp_path / f"{grid['name']}.yaml"
    path.write_text(yaml.safe_dump(grid))
    return path


def command(*args: str) -> list[str]:
    return [sys.executable, "-m", *args]


def run(*args: str, env: dict | None = None, timeout: float = 240) -> subprocess.CompletedProcess:
    out = subprocess.run(command(*args), cwd=REPO, capture_output=True, text=True, timeout=timeout,
                         env={**os.environ, **(env or {})})
    return out


def start(*args: str, log: Path, env: dict | None = None) -> subprocess.Popen:
    """A background process in a session of its own, so that everything it starts can be stopped."""
    return subprocess.Popen(command(*args), cwd=REPO, stdout=log.open("w"), stderr=subprocess.STDOUT,
                            start_new_session=True, env={**os.environ, **(env or {})})


def processes() -> dict[int, tuple[int, int]]:
    """pid -> (parent pid, process group) of every process, from /proc."""
    table = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        table[int(stat.parent.name)] = (int(fields[1]), int(fields[2]))
    return table


def stop_group(process: subprocess.Popen) -> None:
    """SIGKILL a process started by ``start`` (a session leader), every process in its group and
    all their descendants (Ray puts its workers in groups of their own), at once."""
    table = processes()
    doomed = {pid for pid, (_, group) in table.items() if group == process.pid} | {process.pid}
    grown = True
    while grown:
        children = {pid for pid, (parent, _) in table.items() if parent in doomed} - doomed
        doomed |= children
        grown = bool(children)
    for pid in doomed:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    process.wait(30)


def wait_for(condition, timeout: float, what: str, interval: float = 0.5):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(interval)
    raise TimeoutError(f"waited {timeout:.0f} s for {what}")


def parquet_rows(results: Path) -> int:
    """Rows in the trials table as written (without dedup); 0 before the first part file."""
    import pyarrow.dataset as ds

    folder = results / "trials"
    if not any(folder.glob("*.parquet")):
        return 0
    return ds.dataset(folder, format="parquet").count_rows()


def trial_runs(tracking_uri: str, experiment: str) -> list:
    """Active MLflow child runs (one per trial) of an experiment."""
    from mlflow.entities import ViewType
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri)
    found = client.get_experiment_by_name(experiment)
    if found is None:
        return []
    return list(client.search_runs([found.experiment_id], "tags.`nerfloc.role` = 'trial'", ViewType.ACTIVE_ONLY,
                                   max_results=10000))


def descendants(root: int) -> set[int]:
    """``root`` and every process below it (from /proc)."""
    table = processes()
    found, grown = {root}, True
    while grown:
        children = {pid for pid, (parent, _) in table.items() if parent in found} - found
        found |= children
        grown = bool(children)
    return found


def socket_inodes(pid: int) -> set[str]:
    inodes = set()
    try:
        for fd in Path(f"/proc/{pid}/fd").iterdir():
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[len("socket:["):-1])
    except OSError:
        pass
    return inodes


def proc_address(hex_address: str) -> tuple[str, int]:
    """(IP, port) of an address as /proc/net/tcp{,6} writes it (32-bit words in host byte order)."""
    import ipaddress

    ip, port = hex_address.split(":")
    raw = b"".join(bytes.fromhex(ip[i:i + 8])[::-1] for i in range(0, len(ip), 8))
    return str(ipaddress.ip_address(raw)), int(port, 16)


def listening_sockets(pids: set[int]) -> set[tuple[str, str, int]]:
    """(process name, IP, port) of every TCP socket in LISTEN state that one of ``pids`` holds.
    /proc/<pid>/net/tcp lists the whole network namespace, so sockets are matched to the
    processes by the inodes of their file descriptors."""
    found = set()
    for pid in pids:
        inodes = socket_inodes(pid)
        if not inodes:
            continue
        try:
            name = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
            lines = [line.split() for table in ("tcp", "tcp6")
                     for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]]
        except OSError:
            continue
        found |= {(name, *proc_address(f[1])) for f in lines if f[3] == "0A" and f[9] in inodes}
    return found


def is_loopback(ip: str) -> bool:
    import ipaddress

    address = ipaddress.ip_address(ip)
    return (getattr(address, "ipv4_mapped", None) or address).is_loopback
