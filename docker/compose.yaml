# One machine's nerfloc cluster: a Ray head, a GPU worker, an MLflow tracking server, and a
# volume shared by the Ray nodes for data, field checkpoints and results, mounted at /shared and
# used as their working directory (so a grid's relative `results.dir` and `models` land there).
#
#   export RAY_AUTH_TOKEN=$(python3 -c "import secrets; print(secrets.token_hex(32))")
#   docker compose -f docker/compose.yaml up -d --build
#   docker compose -f docker/compose.yaml exec ray-head \
#       python -m orchestrator.launch /opt/nerfloc/experiments/full_grid.yaml --address ray-head:6379
#
# Published ports bind the host's loopback (127.0.0.1) unless NERFLOC_BIND_ADDRESS says otherwise:
# Ray dashboard http://127.0.0.1:8265 (it needs the token), Ray client 127.0.0.1:10001,
# MLflow http://127.0.0.1:5000. Ray nodes on several machines need host networking instead of
# this file's bridge network: docs/cluster.md.

name: nerfloc

x-image: &image
  image: nerfloc:0.1.0
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true

x-ray-node: &ray-node
  <<: *image
  shm_size: 8gb  # Ray's object store lives in /dev/shm
  working_dir: /shared
  volumes:
    - shared:/shared
  environment:
    RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN to the cluster token (docs/cluster.md)}
    NERFLOC_DATA_ROOT: /shared/data
    MLFLOW_TRACKING_URI: http://mlflow:5000

services:
  ray-head:
    <<: *ray-node
    command:
      - --head
      - --port=6379
      - --ray-client-server-port=10001
      - --dashboard-host=0.0.0.0
      - --dashboard-port=8265
      - --node-manager-port=8076
      - --object-manager-port=8077
      - --min-worker-port=10002
      - --max-worker-port=10100
      - --num-gpus=0  # the head drives the grid; trials run on the GPU workers
    ports:
      - "${NERFLOC_BIND_ADDRESS:-127.0.0.1}:8265:8265"
      - "${NERFLOC_BIND_ADDRESS:-127.0.0.1}:10001:10001"
    healthcheck:
      test: ["CMD", "ray", "health-check", "--address=127.0.0.1:6379"]
      interval: 10s
      timeout: 10s
      retries: 12
      start_period: 20s

  # One worker container holding all the host's NVIDIA GPUs (`count: all`); Ray gives each
  # trial worker its share of a GPU through CUDA_VISIBLE_DEVICES.
  ray-worker:
    <<: *ray-node
    command:
      - --address=ray-head:6379
      - --node-manager-port=8076
      - --object-manager-port=8077
      - --min-worker-port=10002
      - --max-worker-port=10100
    depends_on:
      ray-head:
        condition: service_healthy
    restart: unless-stopped  # rejoins the cluster after a head restart
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: all
              capabilities: [gpu]

  mlflow:
    <<: *image
    entrypoint: ["mlflow", "server"]
    command:
      - --host=0.0.0.0
      - --port=5000
      - --workers=1
      - --backend-store-uri=sqlite:////mlflow/store/mlflow.db
      - --artifacts-destination=/mlflow/artifacts
      - --allowed-hosts=mlflow:5000,localhost:*,127.0.0.1:*
    environment:
      MLFLOW_SERVER_ENABLE_JOB_EXECUTION: "false"
    volumes:
      - mlflow-store:/mlflow/store
      - mlflow-artifacts:/mlflow/artifacts
    ports:
      - "${NERFLOC_BIND_ADDRESS:-127.0.0.1}:5000:5000"

volumes:
  shared:
  mlflow-store:
  mlflow-artifacts:
