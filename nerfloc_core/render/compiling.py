"""``torch.compile`` for the CPU inference kernels, where it pays.

A kernel is a plain tensor function (the grid field's lookup, the occupancy test's cell lookup).
Wrapped in :func:`compiled_when_it_pays`, it runs eagerly until the process has pushed
``COMPILE_AFTER_ROWS`` rows through it on the CPU, then through ``torch.compile`` (inductor's
C++: the index arithmetic and element-wise steps fused into a few loops). Compiling costs about
5 s a process with inductor's disk cache warm, 18 s the first time on a machine, so short runs,
the tests and the quickstart never pay it, while a grid worker does once. On the real scenes'
trials the compiled kernels agree with the eager ones to one float32 ulp, and the trials'
outcomes are identical (BENCHMARKS.md, "The torch path").

``NERFLOC_COMPILE`` chooses: ``auto`` (the default: after ``COMPILE_AFTER_ROWS`` rows), ``always``
(from the first call) or ``never``. Where compiling fails (no C++ compiler, an unsupported
platform) the kernel warns once and stays eager; GPU tensors always run eagerly.
"""

from __future__ import annotations

import functools
import os
import warnings

import torch

COMPILE_ENV = "NERFLOC_COMPILE"
POLICIES = ("auto", "always", "never")
COMPILE_AFTER_ROWS = 20_000_000  # about 14 paper-setting fern trials (8 s), more than a warm compile


def compile_policy() -> str:
    """``$NERFLOC_COMPILE``: auto, always or never (default auto)."""
    policy = os.environ.get(COMPILE_ENV, "auto").strip().lower() or "auto"
    if policy not in POLICIES:
        raise ValueError(f"${COMPILE_ENV} must be one of {', '.join(POLICIES)}, got {policy!r}")
    return policy


def compiled_when_it_pays(kernel):
    """Decorate a tensor function whose first argument has one row per item of work: it runs
    compiled (dynamic shapes) once the policy says so, eagerly otherwise or where that fails."""
    state = {"rows": 0, "compiled": None, "failed": False}

    @functools.wraps(kernel)
    def run(first: torch.Tensor, *args):
        if not use_compiled(state, first):
            return kernel(first, *args)
        if state["compiled"] is None:
            state["compiled"] = torch.compile(kernel, dynamic=True)
        try:  # detached (views without their base) and without duck sizing, so that no guard
            # depends on whether an input is a view or on sizes that merely coincide (no recompiles)
            inputs = [a.detach() if isinstance(a, torch.Tensor) else a for a in (first, *args)]
            with torch.fx.experimental._config.patch(use_duck_shape=False):
                return state["compiled"](*inputs)
        except Exception as error:  # a missing compiler surfaces here, at the first call
            state["failed"] = True
            warnings.warn(f"{kernel.__name__}: torch.compile failed, running eagerly ({type(error).__name__}: "
                          f"{str(error).splitlines()[0] if str(error) else ''})", RuntimeWarning, stacklevel=2)
            return kernel(first, *args)

    run.state = state
    return run


def use_compiled(state: dict, first: torch.Tensor) -> bool:
    """Whether this call runs the compiled kernel (counting its rows under auto)."""
    if state["failed"] or first.device.type != "cpu" or first.shape[0] < 2 or torch.is_grad_enabled():
        return False  # (inductor specialises sizes 0 and 1; gradients stay on the eager path)
    policy = compile_policy()
    if policy == "never":
        return False
    state["rows"] += first.shape[0]
    return policy == "always" or state["rows"] >= COMPILE_AFTER_ROWS
