# Production layout: each part in its own container on PostgreSQL + Redis.
#   docker compose up -d && docker compose exec api mocaplabel apikeys create NAME --clinic CLINIC
# Every setting is an environment variable read by pydantic-settings (prefix MOCAPLABEL_):
# models_store.settings.Settings (store, queue), services.api.config.ApiSettings (REST limits),
# services.rpc.settings.RpcSettings (MOCAPLABEL_RPC_*). Override them in a .env file beside this one.
# Only the API and gRPC ports are published, and only on the host's loopback: put the TLS-terminating
# reverse proxy of the hospital in front (or set MOCAPLABEL_API_BIND / MOCAPLABEL_RPC_BIND to the one
# interface it must be reached on). PostgreSQL and Redis are never published. Every call needs an API
# key (`docker compose exec api mocaplabel apikeys create NAME --clinic CLINIC`, or `--admin`).

x-common-env: &common-env
  MOCAPLABEL_DATABASE_URL: postgresql+psycopg://mocaplabel:${POSTGRES_PASSWORD:-mocaplabel}@postgres:5432/mocaplabel
  MOCAPLABEL_BROKER_URL: redis://redis:6379/0
  MOCAPLABEL_RESULT_BACKEND: redis://redis:6379/1
  MOCAPLABEL_ARTIFACT_DIR: /var/lib/mocaplabel/artifacts
  MOCAPLABEL_LABEL_QUEUE: label
  MOCAPLABEL_TRAIN_QUEUE: train
  MOCAPLABEL_INSTALL_DEFAULT_MODEL: "true"

x-app: &app
  build: .
  image: mocaplabel:latest
  restart: unless-stopped
  environment:
    <<: *common-env
  volumes:
    - artifacts:/var/lib/mocaplabel/artifacts
  depends_on:
    postgres:
      condition: service_healthy
    redis:
      condition: service_healthy

services:
  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_USER: mocaplabel
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-mocaplabel}
      POSTGRES_DB: mocaplabel
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U mocaplabel -d mocaplabel"]
      interval: 5s
      timeout: 3s
      retries: 20

  redis:
    image: redis:7
    restart: unless-stopped
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20

  api:
    <<: *app
    command: ["uvicorn", "services.api.main:app", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
    environment:
      <<: *common-env
      MOCAPLABEL_MAX_UPLOAD_BYTES: "67108864"
      MOCAPLABEL_SPOOL_DIR: /tmp/mocaplabel-uploads
    ports:
      - "${MOCAPLABEL_API_BIND:-127.0.0.1}:8000:8000"
    healthcheck:
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4)"]
      interval: 15s
      timeout: 5s
      start_period: 60s
      retries: 3

  rpc:
    <<: *app
    command: ["mocaplabel", "rpc"]
    environment:
      <<: *common-env
      MOCAPLABEL_RPC_HOST: 0.0.0.0
      MOCAPLABEL_RPC_PORT: "50051"
    ports:
      - "${MOCAPLABEL_RPC_BIND:-127.0.0.1}:50051:50051"
    healthcheck:
      test: ["CMD", "python", "-c",
             "import grpc; from grpc_health.v1 import health_pb2 as h, health_pb2_grpc as g; import sys; ch = grpc.insecure_channel('127.0.0.1:50051'); sys.exit(0 if g.HealthStub(ch).Check(h.HealthCheckRequest(), timeout=4).status == 1 else 1)"]
      interval: 15s
      timeout: 5s
      start_period: 60s
      retries: 3

  worker-label:
    <<: *app
    command: ["celery", "-A", "workers.app:app", "worker", "-Q", "label", "--concurrency", "2",
              "-n", "label@%h", "-l", "INFO"]
    healthcheck:
      test: ["CMD-SHELL", "celery -A workers.app:app inspect ping -d label@$$HOSTNAME --timeout 5"]
      interval: 30s
      timeout: 15s
      start_period: 60s
      retries: 3

  worker-train:
    <<: *app
    command: ["celery", "-A", "workers.app:app", "worker", "-Q", "train", "--concurrency", "1",
              "--prefetch-multiplier", "1", "-n", "train@%h", "-l", "INFO"]
    healthcheck:
      test: ["CMD-SHELL", "celery -A workers.app:app inspect ping -d train@$$HOSTNAME --timeout 5"]
      interval: 30s
      timeout: 15s
      start_period: 60s
      retries: 3

  beat:
    <<: *app
    command: ["celery", "-A", "workers.app:app", "beat", "-l", "INFO",
              "--schedule", "/var/lib/mocaplabel/beat/celerybeat-schedule"]
    volumes:
      - artifacts:/var/lib/mocaplabel/artifacts
      - beat:/var/lib/mocaplabel/beat
    healthcheck:
      test: ["CMD-SHELL", "test -s /var/lib/mocaplabel/beat/celerybeat-schedule"]
      interval: 30s
      timeout: 5s
      start_period: 60s
      retries: 3

volumes:
  pgdata:
  redisdata:
  artifacts:
  beat:
