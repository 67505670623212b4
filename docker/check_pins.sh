#!/usr/bin/env bash
# Does everything the image installs resolve, as binary wheels, for the image's Python and platform?
# Asks PyPI (and TORCH_INDEX) with `pip install --dry-run`: reads metadata, downloads no wheels,
# needs no Docker engine. Prints torch and its CUDA packages; exits non-zero if anything fails.
#
#   bash docker/check_pins.sh [python-version (default 3.12, the image's)]
set -euo pipefail
cd "$(dirname "$0")/.."
python_version="${1:-3.12}"
torch_index="$(sed -n 's/^ARG TORCH_INDEX=//p' docker/Dockerfile)"
platforms=(--platform manylinux2014_x86_64 --platform linux_x86_64)
for minor in $(seq 17 39); do platforms+=(--platform "manylinux_2_${minor}_x86_64"); done
report="$(mktemp)"
trap 'rm -f "$report"' EXIT
# --isolated: ignore this machine's pip configuration (local wheel folders, constraints).
python -m pip --isolated install --dry-run --quiet --ignore-installed --only-binary=:all: \
    --python-version "$python_version" "${platforms[@]}" --target "$(mktemp -d)" \
    --index-url "$torch_index" --extra-index-url https://pypi.org/simple \
    -c docker/constraints.txt ".[dev]" --report "$report"
python - "$report" "$python_version" <<'PY'
import json, sys
installs = json.load(open(sys.argv[1]))["install"]
names = {i["metadata"]["name"]: i["metadata"]["version"] for i in installs}
cuda = sorted(f"{n}=={v}" for n, v in names.items() if n.startswith(("nvidia-", "cuda-")))
print(f"Python {sys.argv[2]}, manylinux x86_64: {len(installs)} packages resolve; torch=={names['torch']}")
print("CUDA packages: " + ", ".join(cuda))
PY
