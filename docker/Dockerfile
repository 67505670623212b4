# nerfloc head/worker image: a Ray node (head or worker) with a CUDA build of torch and this
# project installed. The same image serves MLflow (docker/compose.yaml overrides the entrypoint).
#
#   docker build -f docker/Dockerfile -t nerfloc:0.1.0 .        (from the repository root)
#
# The entrypoint is `ray start --block`; the default arguments make a worker that joins the head
# `ray-head:6379` (the compose service); compose and docs/cluster.md give the head's arguments
# and a worker's on other machines. No credentials are baked in: give them at run time (Ray's
# cluster token as RAY_AUTH_TOKEN, or a mounted file named by RAY_AUTH_TOKEN_PATH).
FROM nvidia/cuda:12.8.1-runtime-ubuntu22.04

# torch from the PyTorch CUDA index; keep TORCH_VERSION equal to the pin in docker/constraints.txt.
ARG TORCH_VERSION=2.13.0
ARG TORCH_CUDA=cu128
ARG PIP_VERSION=26.3

SHELL ["/bin/bash", "-o", "pipefail", "-c"]

# Ubuntu 22.04's own Python 3.11. The base image's tag fixes the Ubuntu release; apt package
# versions within a release change only by security updates, so they are not pinned here.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3.11 python3.11-venv \
    && rm -rf /var/lib/apt/lists/*

ENV VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python3.11 -m venv "$VIRTUAL_ENV" \
    && pip install --no-cache-dir "pip==${PIP_VERSION}" \
    && pip install --no-cache-dir --index-url "https://download.pytorch.org/whl/${TORCH_CUDA}" "torch==${TORCH_VERSION}"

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
RUN groupadd --gid 1000 nerfloc \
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
