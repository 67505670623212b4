#!/usr/bin/env bash
# GPU check for a machine with an NVIDIA GPU: the CUDA-marked tests, then the NeRF MLP field
# rendered in fp32, TF32 and bf16 (benchmarks/gpu_check.py: points/s, difference to fp32, and the
# projected time of the full grid on this GPU). Record its figures in BENCHMARKS.md.
#
#   bash benchmarks/gpu_check.sh [gpu_check.py options, e.g. --checkpoint lego.tar]
#   bash benchmarks/gpu_check.sh --cpu     # smoke run of the render check on the CPU, no CUDA tests
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"  # benchmarks import the checkout, installed or not

if [[ " $* " != *" --cpu "* ]]; then
  echo "== CUDA tests (pytest -m cuda)"
  python -m pytest -m cuda -q -rs -p no:cacheprovider  # no cache: the image's user may not write its checkout
fi
echo "== NeRF MLP field: fp32 / TF32 / bf16"
python benchmarks/gpu_check.py "$@"
