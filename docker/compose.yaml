# The distributed DockAnywhere stack on one Docker host: the API, Celery workers, Redis (broker),
# an S3-compatible object store (MinIO) and PostgreSQL (job and dataset records).
#
#   DOCKANYWHERE_API_TOKENS=secret1,secret2 docker compose -f docker/compose.yaml up --build
#   docker compose -f docker/compose.yaml up --scale worker=3      # more workers
#
# The API listens on http://localhost:8000 (status page at /, OpenAPI at /docs). Artifacts are downloaded
# through presigned URLs signed for DOCKANYWHERE_S3_PUBLIC_ENDPOINT_URL (default http://localhost:9000,
# the S3 port published below), so clients on this host can fetch them without the API's credentials.
# Every long-running service has a healthcheck; each dependant waits for `service_healthy`
# (the one-shot bucket step for `service_completed_successfully`).

name: dockanywhere

x-s3-credentials: &s3-credentials
  AWS_ACCESS_KEY_ID: ${DOCKANYWHERE_S3_ACCESS_KEY:-dockanywhere}
  AWS_SECRET_ACCESS_KEY: ${DOCKANYWHERE_S3_SECRET_KEY:-dockanywhere-secret}
  AWS_DEFAULT_REGION: us-east-1

# What the API and the workers share. The API tokens are the API's alone: a worker parses uploaded files
# and never authenticates anyone, so a file that makes a parser read its environment finds no token. Both
# need the object store's keys (the workers read uploads and write artifacts) and the records database.
# The API validates uploads in a child process that gets none of these variables (service/ingest.py).
x-dockanywhere-env: &dockanywhere-env
  <<: *s3-credentials
  DOCKANYWHERE_REDIS_URL: redis://redis:6379/0
  DOCKANYWHERE_STORAGE_URL: s3://${DOCKANYWHERE_BUCKET:-dockanywhere}/artifacts
  DOCKANYWHERE_S3_ENDPOINT_URL: http://s3:9000
  DOCKANYWHERE_S3_PUBLIC_ENDPOINT_URL: ${DOCKANYWHERE_S3_PUBLIC_ENDPOINT_URL:-http://localhost:9000}
  DOCKANYWHERE_S3_REGION: us-east-1
  DOCKANYWHERE_DATABASE_URL: postgresql+psycopg://dockanywhere:${DOCKANYWHERE_DB_PASSWORD:-dockanywhere}@postgres:5432/dockanywhere
  DOCKANYWHERE_DATA_DIR: /var/lib/dockanywhere

services:
  api:
    build:
      context: ..
      dockerfile: docker/Dockerfile.api
      args:
        PIP_EXTRA_INDEX_URL: ${PIP_EXTRA_INDEX_URL:-}
    image: dockanywhere-api:latest
    environment:
      <<: *dockanywhere-env
      DOCKANYWHERE_API_TOKENS: ${DOCKANYWHERE_API_TOKENS:?set DOCKANYWHERE_API_TOKENS=token1,token2}
    ports:
      - "${DOCKANYWHERE_API_PORT:-8000}:8000"
    volumes:
      - api-data:/var/lib/dockanywhere
    depends_on:
      redis:
        condition: service_healthy
      postgres:
        condition: service_healthy
      s3:
        condition: service_healthy
      s3-init:
        condition: service_completed_successfully
    healthcheck:
      # Ready: broker, object store and records reachable (/healthz only says the process answers).
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4)"]
      interval: 10s
      timeout: 5s
      start_period: 30s
      retries: 5
    restart: unless-stopped

  worker:
    build:
      context: ..
      dockerfile: docker/Dockerfile.worker
      args:
        PIP_EXTRA_INDEX_URL: ${PIP_EXTRA_INDEX_URL:-}
    image: dockanywhere-worker:latest
    environment: *dockanywhere-env
    volumes:
      - worker-data:/var/lib/dockanywhere
    depends_on:
      api:  # the API creates the record tables and re-queues accepted jobs at start-up
        condition: service_healthy
      redis:
        condition: service_healthy
      postgres:
        condition: service_healthy
      s3:
        condition: service_healthy
    healthcheck:
      test: ["CMD-SHELL",
             "celery -A dockanywhere.worker.app inspect ping --destination \"celery@$$(hostname)\" --timeout 10 >/dev/null"]
      interval: 30s
      timeout: 20s
      start_period: 60s
      retries: 3
    stop_grace_period: 60s  # let a running task finish its current part (acks_late redelivers otherwise)
    restart: unless-stopped

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  s3:
    image: minio/minio:RELEASE.2025-04-22T22-12-26Z
    command: ["server", "/data", "--address", ":9000", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: ${DOCKANYWHERE_S3_ACCESS_KEY:-dockanywhere}
      MINIO_ROOT_PASSWORD: ${DOCKANYWHERE_S3_SECRET_KEY:-dockanywhere-secret}
    ports:
      - "${DOCKANYWHERE_S3_PORT:-9000}:9000"
    volumes:
      - s3-data:/data
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      timeout: 5s
      retries: 10
    restart: unless-stopped

  s3-init:
    # One-shot: create the artifacts bucket (idempotent), then exit 0.
    image: minio/minio:RELEASE.2025-04-22T22-12-26Z
    environment:
      MINIO_ROOT_USER: ${DOCKANYWHERE_S3_ACCESS_KEY:-dockanywhere}
      MINIO_ROOT_PASSWORD: ${DOCKANYWHERE_S3_SECRET_KEY:-dockanywhere-secret}
      BUCKET: ${DOCKANYWHERE_BUCKET:-dockanywhere}
    entrypoint: ["/bin/sh", "-c"]
    command:
      - mc alias set store http://s3:9000 "$$MINIO_ROOT_USER" "$$MINIO_ROOT_PASSWORD" && mc mb --ignore-existing "store/$$BUCKET"
    depends_on:
      s3:
        condition: service_healthy
    restart: "no"

  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: dockanywhere
      POSTGRES_PASSWORD: ${DOCKANYWHERE_DB_PASSWORD:-dockanywhere}
      POSTGRES_DB: dockanywhere
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U dockanywhere -d dockanywhere"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

volumes:
  api-data:
  worker-data:
  redis-data:
  s3-data:
  postgres-data:
