"""The launch's Ray: a local Ray on loopback only, or a cluster joined with token authentication;
the grid checked against it; the fields stage run on it.

Ray, and the modules that import it, are imported inside the functions: ``launch`` imports this
module before it sets RAY_LOOPBACK_ENV, which Ray reads when it is imported."""

from __future__ import annotations

import argparse
import atexit
import logging
import shutil
import socket
import tempfile

from nerfloc_core.logs import log as logger
from orchestrator.exits import LaunchError
from orchestrator.grid import Grid
from orchestrator.plan import Plan
from orchestrator.scene import Scene
from orchestrator.stopping import STOPPING, catch_stop_signals

# Ray 2.61's servers (GCS, raylet, object manager, workers' gRPC, agents) listen on loopback only when
# the node's address is 127.0.0.1, but ray.init turns _node_ip_address="127.0.0.1" into the machine's
# external address (resolve_ip_for_localhost, ray/_private/services.py:782) unless this variable is
# false when ray is imported (ray_constants.ENABLE_RAY_CLUSTER; it also stops `ray start --address`).
RAY_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def check_cluster_auth(allow_no_auth: bool) -> None:
    """A cluster launch needs Ray's token authentication on, unless the user says otherwise."""
    from ray._private.authentication.authentication_utils import is_token_auth_enabled

    try:
        enabled = is_token_auth_enabled()
    except ValueError as error:  # an RAY_AUTH_MODE Ray does not know
        raise LaunchError(str(error)) from error
    if not enabled and not allow_no_auth:
        raise LaunchError("RAY_AUTH_MODE=disabled: without token authentication anyone who reaches the cluster "
                          "can run code on it; unset RAY_AUTH_MODE (token is the default) or pass --allow-no-auth")


HEAD_CONNECT_SECONDS = 10.0  # how long a launch waits to reach an --address head before it gives up


def start_ray(address: str | None) -> None:
    """Join the cluster at ``address``, or start a local Ray on loopback only whose session folder
    (sockets, logs) is private to this user; LaunchError (exit 1) where Ray cannot be reached or
    does not start."""
    import ray
    from ray._private.services import resolve_ip_for_localhost

    if address:
        check_reachable(address)
        init_ray(ray, address=address, include_dashboard=False, log_to_driver=True)
        return
    # always a new local Ray (never a cluster someone else started on this machine), on loopback only
    if resolve_ip_for_localhost("127.0.0.1") != "127.0.0.1":
        raise LaunchError(f"a local Ray would listen on {resolve_ip_for_localhost('127.0.0.1')}, not 127.0.0.1 only: "
                          f"{RAY_LOOPBACK_ENV}=0 must be set before ray is imported (launch.main does this)", 1)
    # log_to_driver: workers' warnings (e.g. the native kernel's fallback) reach the user; Ray folds
    # the same line from many workers into one ("[repeated Nx across cluster]")
    init_ray(ray, address="local", include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=True,
             _temp_dir=private_temp_dir())


def init_ray(ray, **options) -> None:
    """``ray.init(**options)``, its own lines at the launch's level (info at most: Ray's debug lines are many)."""
    try:
        ray.init(**options, logging_level=max(logging.INFO, logger.getEffectiveLevel()))
        if STOPPING["caught"]:
            catch_stop_signals()
    except Exception as error:  # Ray's own failures (a node that timed out starting, ...) come as many types
        last = (str(error).strip().splitlines() or [""])[-1]
        raise LaunchError(f"Ray did not start: {type(error).__name__}: {last}", 1) from error


def check_reachable(address: str) -> None:
    """LaunchError unless something answers at the head's ``host:port`` within HEAD_CONNECT_SECONDS
    (``ray.init`` itself waits for ever for a head that is not there)."""
    host, _, port = address.split("://")[-1].rpartition(":")
    if not host or not port.isdigit():
        return  # "auto" and the like: Ray finds the head itself
    try:
        socket.create_connection((host, int(port)), timeout=HEAD_CONNECT_SECONDS).close()
    except OSError as error:
        raise LaunchError(f"cannot reach the Ray head at {address} within {HEAD_CONNECT_SECONDS:g} s "
                          f"({error.strerror or error}): is `ray start --head` running there?", 1) from error


def private_temp_dir() -> str:
    """A new folder only this user can enter (``mkdtemp``: 0700), short enough for the Unix socket
    paths Ray makes under it, deleted at exit: Ray's default ``/tmp/ray`` session folders are
    world-writable, so another user could replace the launch's sockets."""
    base = tempfile.gettempdir()
    folder = tempfile.mkdtemp(prefix="nerfloc-ray-", dir=base if len(base) <= 40 else "/tmp")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)  # registered before ray.init: runs after Ray's own
    return folder


def check_resources(grid: Grid) -> None:
    from orchestrator.placement import unfit_resources

    res = grid.resources
    unfit = unfit_resources(res.num_cpus, res.num_gpus, res.train_num_gpus)
    if unfit:
        raise LaunchError(f"the cluster cannot run this grid: {'; '.join(unfit)} "
                          "(lower it with --set resources.<name>=..., or add a bigger node)")



def start_cluster(plan: Plan, args: argparse.Namespace) -> list[Scene]:
    """Start (or join) Ray, check the grid fits it, and make the missing fields (the fields stage);
    returns the scenes of the datasets present."""
    from orchestrator import fields_cache

    grid, res = plan.grid, plan.grid.resources
    start_ray(args.address)
    check_resources(grid)
    scenes = [fields_cache.scene_for(grid, d, plan.data_root, plan.models)
              for d in grid.datasets if d.name not in set(plan.missing)]
    trained, rendered = fields_cache.prepare(scenes, res.num_cpus, res.train_num_gpus, not args.no_progress)
    if trained or rendered:
        logger.info(f"fields stage done: trained {trained} field(s), rendered {rendered} dataset(s)")
    return scenes
