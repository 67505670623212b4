# nerfloc head/worker image: a Ray node (head or worker) with a CUDA build of torch and this
# project installed. The same image serves MLflow (docker/compose.yaml overrides the entrypoint).
#
#   docker build -f docker/Dockerfile -t nerfloc:0.1.0 .        (from the repository root)
#
# The entrypoint is `ray start --block`; the default arguments make a worker that joins the head
# `ray-head:6379` (the compose service); compose and docs/cluster.md give the head's arguments
# and a worker's on other machines. No credentials are baked in: give them at run time (Ray's
# cluster token as RAY_AUTH_TOKEN, or a mounted file named by RAY_AUTH_TOKEN_PATH).
FROM nvidia/cuda:13.0.1-runtime-ubuntu24.04

# torch from PyPI, whose Linux x86_64 wheel of 2.13.0 is the CUDA 13.0 build (it needs an NVIDIA
# driver >= 580). For an older driver, build with TORCH_INDEX=https://download.pytorch.org/whl/cu128
# (or another CUDA index). Keep TORCH_VERSION equal to the pin in docker/constraints.txt.
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX=https://pypi.org/simple
ARG PIP_VERSION=26.3

SHELL ["/bin/bash", "-o", "pipefail", "-c"]

# Ubuntu 24.04's own Python 3.12 (22.04's apt python3.11 is the 3.11.0 release candidate, which
# torch's compiler stack does not import). The base image's tag fixes the Ubuntu release; apt package
# versions within a release change only by security updates, so they are not pinned here. g++ (and
# the gcc it brings) and the Python headers: CPU workers build the grid field's native kernel
# (nerfloc_core/render/native) and the torch path's torch.compile kernels (nerfloc_core/render/compiling.py);
# without a compiler they warn and run the torch path eagerly.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3.12 python3.12-venv python3.12-dev g++ \
    && rm -rf /var/lib/apt/lists/*

ENV VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python3.12 -m venv "$VIRTUAL_ENV" \
    && pip install --no-cache-dir "pip==${PIP_VERSION}" \
    && pip install --no-cache-dir --index-url "${TORCH_INDEX}" "torch==${TORCH_VERSION}"

WORKDIR /opt/nerfloc
COPY docker/constraints.txt docker/constraints.txt
COPY pyproject.toml README.md ./
COPY nerfloc_core nerfloc_core
COPY orchestrator orchestrator
# torch is already installed; the constraints pin it and everything else to the tested versions.
RUN pip install --no-cache-dir -c docker/constraints.txt ".[dev]" \
    && pip check

# Grids, benchmarks (benchmarks/gpu_check.sh) and tests (pytest -m cuda) run from this folder.
COPY experiments experiments
COPY benchmarks benchmarks
COPY tests tests

# Unprivileged user. Compose mounts volumes on /shared (data, fields, results) and /mlflow (the
# tracking store and artifacts); a new named volume takes its mount point's owner from here.
# (Ubuntu 24.04 images ship a user "ubuntu" with uid 1000: it makes way for ours.)
RUN if id ubuntu > /dev/null 2>&1; then userdel --remove ubuntu; fi \
    && groupadd --gid 1000 nerfloc \
    && useradd --create-home --uid 1000 --gid 1000 --shell /bin/bash nerfloc \
    && mkdir -p /shared /mlflow/store /mlflow/artifacts \
    && chown -R 1000:1000 /shared /mlflow
USER 1000:1000
ENV NERFLOC_DATA_ROOT=/shared/data

# Ray: GCS 6379, client server 10001, dashboard 8265, node and object managers 8076-8077,
# workers 10002-10100 (the ports compose and docs/cluster.md pass to `ray start`). MLflow: 5000.
EXPOSE 6379 8265 10001 8076 8077 10002-10100 5000

ENTRYPOINT ["ray", "start", "--block"]
CMD ["--address=ray-head:6379", "--node-manager-port=8076", "--object-manager-port=8077", "--min-worker-port=10002", "--max-worker-port=10100"]
