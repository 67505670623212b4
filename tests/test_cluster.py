"""A two-node Ray cluster on 127.0.0.1: a grid runs across both nodes; killing the second node
mid-run still gives every trial exactly once, with results on a path and on a file:// URI."""

from __future__ import annotations

import socket
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from orchestrator.grid import expand, load_grid
from orchestrator.storage import ResultStore
from orchestrator_support import REPO, parquet_rows, run, small_grid, stop_group, wait_for

pytestmark = pytest.mark.slow


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ray_node(temp_dir: Path, log: Path, head_port: int, head: bool) -> subprocess.Popen:
    """``ray start --block`` for one node on 127.0.0.1 (1 CPU), in a session of its own; ready when
    its log says "Ray runtime started"."""
    role = ["--head", f"--port={head_port}", "--include-dashboard=false"] if head \
        else [f"--address=127.0.0.1:{head_port}"]
    ports = {p: free_port() for p in ("node-manager-port", "object-manager-port", "dashboard-agent-listen-port",
                                      "dashboard-agent-grpc-port", "runtime-env-agent-port", "metrics-export-port")}
    args = [str(Path(sys.executable).parent / "ray"), "start", *role, "--node-ip-address=127.0.0.1",
            "--num-cpus=1", "--num-gpus=0", f"--temp-dir={temp_dir}", "--disable-usage-stats", "--block",
            *(f"--{name}={port}" for name, port in ports.items())]
    return subprocess.Popen(args, cwd=REPO, stdout=log.open("w"), stderr=subprocess.STDOUT, start_new_session=True)


def node_ids(results: str) -> set[str]:
    trials = ResultStore(results).read("trials").to_pandas()
    return {w.split("/")[0] for w in trials["worker"].dropna()}


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    # Ray 2.61 starts clusters with token authentication on; a fresh machine has no token yet, so
    # the nodes and the driver (which inherit the environment) share one made for this cluster.
    with pytest.MonkeyPatch.context() as env:
        env.setenv("RAY_AUTH_TOKEN", uuid.uuid4().hex + uuid.uuid4().hex)
        yield from start_head(tmp_path_factory)


def start_head(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cluster")
    temp_dir = Path(f"/tmp/nerfloc-ray-{uuid.uuid4().hex[:6]}")  # short: Ray's socket paths have a length limit
    port = free_port()
    node = ray_node(temp_dir, folder / "head.log", port, head=True)
    try:
        wait_for(lambda: "Ray runtime started" in (folder / "head.log").read_text(), 120, "the head node")
        yield port, temp_dir, folder
    finally:
        stop_group(node)


@pytest.mark.parametrize("on_uri", [False, True], ids=["path", "file-uri"])
def test_grid_runs_across_two_nodes_and_survives_losing_one(head, tmp_path, on_uri):
    port, temp_dir, folder = head
    results_dir = tmp_path / "results"
    results = f"file://{results_dir}" if on_uri else str(results_dir)
    grid = small_grid(tmp_path, results, seeds=[0, 1], iterations=20, n_pixels=[100],
                      resources={"num_cpus": 1, "trials_per_call": 1, "workers": 2})
    n_trials = len(expand(load_grid(grid)))
    second = ray_node(temp_dir, tmp_path / "node2.log", port, head=False)
    try:
        wait_for(lambda: "Ray runtime started" in (tmp_path / "node2.log").read_text(), 120, "the second node")
        driver = subprocess.Popen([sys.executable, "-m", "orchestrator.launch", str(grid), "--address", f"127.0.0.1:{port}",
                                   "--no-aggregate", "--no-progress"], cwd=REPO, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True)
        wait_for(lambda: parquet_rows(results_dir) and len(node_ids(results)) == 2, 240, "trials on both nodes")
        written = parquet_rows(results_dir)
    finally:
        stop_group(second)  # the second node's raylet, its workers and agents, mid-run
    output, _ = driver.communicate(timeout=300)
    assert driver.returncode == 0, output
    assert written < n_trials  # the node was lost mid-grid
    trials = ResultStore(results).read("trials").to_pandas()
    assert len(trials) == n_trials and trials["trial_id"].is_unique and (trials["status"] == "ok").all(), output
    assert len(node_ids(results)) == 2
    assert (trials["attempts"] > 1).any()  # the trials lost with the node ran again
