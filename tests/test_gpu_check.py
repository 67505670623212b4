"""benchmarks/gpu_check.{py,sh}: the precision comparison, the grid projection, the CPU smoke mode."""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys

import pytest
import torch

from conftest import REPO


def load_gpu_check():
    """benchmarks/gpu_check.py as a module (benchmarks/ is a folder of scripts, not a package)."""
    spec = importlib.util.spec_from_file_location("gpu_check", REPO / "benchmarks" / "gpu_check.py")
    module = sys.modules["gpu_check"] = importlib.util.module_from_spec(spec)  # dataclasses look it up
    spec.loader.exec_module(module)
    return module


gpu_check = load_gpu_check()
CPU = torch.device("cpu")


def test_psnr_of_known_differences():
    reference = torch.full((4, 8, 3), 0.5)
    assert gpu_check.psnr(reference + 0.1, reference) == pytest.approx(20.0, abs=1e-4)  # MSE 0.01
    assert gpu_check.psnr(reference + 0.01, reference) == pytest.approx(40.0, abs=1e-3)
    assert gpu_check.psnr(reference, reference.clone()) == math.inf


def test_precision_modes_set_and_restore_torch_state():
    before = torch.backends.cuda.matmul.allow_tf32
    with gpu_check.precision("tf32", CPU):
        assert torch.backends.cuda.matmul.allow_tf32
    with gpu_check.precision("bf16", CPU):
        assert not torch.backends.cuda.matmul.allow_tf32
        assert torch.nn.functional.linear(torch.ones(2, 2), torch.ones(2, 2)).dtype == torch.bfloat16
    with gpu_check.precision("fp32", CPU):
        assert not torch.backends.cuda.matmul.allow_tf32
    assert torch.backends.cuda.matmul.allow_tf32 == before
    with pytest.raises(ValueError, match="precision must be one of"):
        with gpu_check.precision("fp16", CPU):
            pass


def test_cpu_check_compares_every_precision_with_fp32():
    batch = gpu_check.fixed_batch(n_poses=2, n_pixels=16, n_pts=8, device=CPU)
    results = gpu_check.check_precisions(gpu_check.build_field(CPU), batch, repeats=1)
    assert [r.precision for r in results] == list(gpu_check.PRECISIONS)
    fp32, tf32, bf16 = results
    assert fp32.max_abs_diff == 0.0 and fp32.psnr_db == math.inf
    assert tf32.max_abs_diff == 0.0  # allow_tf32 changes CUDA matmuls only
    assert bf16.max_abs_diff > 0.0 and math.isfinite(bf16.psnr_db)  # autocast took effect
    assert all(r.points_per_second > 0 for r in results)
    table = gpu_check.report(results, n_trials=10, forward_passes=int(3.6e3 * fp32.points_per_second))
    assert "| fp32 |" in table and table.count("\n") == len(results) + 2
    assert "| 1.0 |" in table  # 3600 s of fp32-rate work is one hour


def test_full_grid_workload_matches_the_paper_grid():
    n_trials, forward_passes = gpu_check.grid_workload(REPO / "experiments" / "full_grid.yaml")
    assert n_trials == 5 * 6 * 2 * 3 * 3 * 11 * 3 == 17_820
    # 20 iterations x sum(N_poses) x sum(N_pixels) x sum(N_pts), over 5 scenes x 6 samplers x 2 modes x 3 seeds
    assert forward_passes == 20 * 375 * 1600 * 112 * 5 * 6 * 2 * 3  # about 2.4e11


@pytest.mark.slow
def test_gpu_check_script_smoke_on_cpu():
    run = subprocess.run(["bash", str(REPO / "benchmarks" / "gpu_check.sh"), "--cpu", "--pixels", "8", "--pts", "8"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "pytest -m cuda" not in run.stdout  # the CUDA tests are skipped in the smoke mode
    for name in gpu_check.PRECISIONS:
        assert f"| {name} |" in run.stdout
    assert "full grid: 17,820 trials" in run.stdout
    assert "unbatched: one 5 poses x 100 pixels x 8 pts trial" in run.stdout


def test_gpu_check_refuses_to_run_without_cuda_unless_told(capsys):
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    with pytest.raises(SystemExit) as exit_info:
        gpu_check.main([])
    assert exit_info.value.code == 2 and "use --cpu" in capsys.readouterr().err


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs an NVIDIA GPU")
def test_gpu_precisions_stay_close_to_fp32():
    device = torch.device("cuda")
    batch = gpu_check.fixed_batch(n_poses=16, n_pixels=256, n_pts=16, device=device)
    fp32, tf32, bf16 = gpu_check.check_precisions(gpu_check.build_field(device), batch, repeats=2)
    assert fp32.max_abs_diff == 0.0
    assert 0.0 < tf32.max_abs_diff < 0.05  # TF32 rounds matmul inputs to 10 mantissa bits
    assert 0.0 < bf16.max_abs_diff < 0.05
    assert min(r.points_per_second for r in (fp32, tf32, bf16)) > 1e6  # any current GPU beats 1M points/s
