# gearwatch scaled out on one or more hosts: PostgreSQL, Redis as the job queue, two API
# replicas behind nginx on one port (:8000), two queue workers, the scheduler (due reports, alarm
# ticks, housekeeping with the raw-file retention, the queue's sweeper), raw files in S3-compatible
# object storage (MinIO here; any S3 endpoint through the AWS_* variables), Prometheus and Grafana.
# Secrets come from docker/.env, e.g.
#   { echo "GEARWATCH_METRICS_TOKEN=$(openssl rand -hex 32)"
#     echo "GEARWATCH_SESSION_SECRET=$(openssl rand -hex 32)"
#     echo "POSTGRES_PASSWORD=$(openssl rand -hex 16)"
#     echo "MINIO_ROOT_PASSWORD=$(openssl rand -hex 16)"; } > docker/.env
#   docker compose -f docker/compose.scaled.yaml up -d
#   docker compose -f docker/compose.scaled.yaml exec api-1 gearwatch keys create --name me --scope admin
# The API replicas share nothing on disk: the database, the queue and the blob store are services,
# each container's data directory holds only its staging files. The session secret is set, so a
# sign-in on one replica holds on the other.
name: gearwatch-scaled

x-gearwatch: &gearwatch
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      EXTRAS: formats,postgres
  image: gearwatch:latest
  environment: &gearwatch-env
    GEARWATCH_DATA_DIR: /data
    GEARWATCH_CACHE_DIR: /cache
    GEARWATCH_DATABASE_URL: postgresql+psycopg://gearwatch:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in docker/.env}@postgres:5432/gearwatch
    GEARWATCH_QUEUE_URL: redis://redis:6379/0
    GEARWATCH_BLOB_URL: s3://gearwatch/raw
    GEARWATCH_RAW_RETENTION_DAYS: "365"
    GEARWATCH_METRICS_TOKEN: ${GEARWATCH_METRICS_TOKEN:?set GEARWATCH_METRICS_TOKEN in docker/.env}
    GEARWATCH_SESSION_SECRET: ${GEARWATCH_SESSION_SECRET:?set GEARWATCH_SESSION_SECRET in docker/.env}
    GEARWATCH_PUBLIC_URL: http://localhost:8000
    # the names the API is reached by: nginx passes the client's Host on; Prometheus scrapes each replica
    GEARWATCH_ALLOWED_HOSTS: '["localhost", "127.0.0.1", "::1", "api-1", "api-2"]'
    AWS_ENDPOINT_URL: http://minio:9000
    AWS_ACCESS_KEY_ID: gearwatch
    AWS_SECRET_ACCESS_KEY: ${MINIO_ROOT_PASSWORD:?set MINIO_ROOT_PASSWORD in docker/.env}
    AWS_REGION: us-east-1
  volumes:
    - gearwatch-cache:/cache  # the twin curves: built once, read by every process
  restart: unless-stopped

x-after-migrate: &after-migrate
  depends_on:
    migrate:
      condition: service_completed_successfully
    redis:
      condition: service_started
    bucket:
      condition: service_completed_successfully

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: gearwatch
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in docker/.env}
      POSTGRES_DB: gearwatch
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "gearwatch", "-d", "gearwatch"]
      interval: 5s
      retries: 20
    restart: unless-stopped
  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]  # queued jobs survive a restart
    volumes:
      - redis-data:/data
    restart: unless-stopped
  minio:
    image: minio/minio:RELEASE.2024-11-07T00-52-20Z
    command: ["server", "/data", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: gearwatch
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:?set MINIO_ROOT_PASSWORD in docker/.env}
    volumes:
      - minio-data:/data
    ports:
      - "9001:9001"  # MinIO's console
    restart: unless-stopped
  bucket:  # the raw files' bucket, made once
    image: minio/mc:RELEASE.2024-11-05T11-29-45Z
    entrypoint: ["/bin/sh", "-c"]
    command: ["mc alias set gw http://minio:9000 gearwatch \"$$MINIO_ROOT_PASSWORD\" && mc mb --ignore-existing gw/gearwatch"]
    environment:
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:?set MINIO_ROOT_PASSWORD in docker/.env}
    depends_on: [minio]
    restart: "no"

  migrate:
    <<: *gearwatch
    command: ["db", "upgrade"]
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"
  api-1:
    <<: [*gearwatch, *after-migrate]
    command: ["serve", "--host", "0.0.0.0", "--port", "8000"]
  api-2:
    <<: [*gearwatch, *after-migrate]
    command: ["serve", "--host", "0.0.0.0", "--port", "8000"]
  worker:
    <<: [*gearwatch, *after-migrate]
    command: ["worker", "--processes", "1", "--threads", "1"]
    environment:
      <<: *gearwatch-env
      GEARWATCH_WORKER_METRICS_HOST: 0.0.0.0  # for Prometheus, on the compose network only (no port published)
    deploy:
      replicas: 2
    healthcheck:
      disable: true  # no HTTP API in a worker; Prometheus scrapes its metrics on 9191
  scheduler:
    <<: [*gearwatch, *after-migrate]
    command: ["scheduler"]
    healthcheck:
      disable: true
  proxy:  # one port for both API replicas
    image: nginx:1.27
    volumes:
      - ./nginx/nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "8000:8000"
    depends_on: [api-1, api-2]
    restart: unless-stopped

  prometheus:
    image: prom/prometheus:v2.55.1
    volumes:
      - ./prometheus/prometheus.scaled.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    secrets:
      - metrics_token
    ports:
      - "9090:9090"
    depends_on: [api-1, api-2, worker]
    restart: unless-stopped
  grafana:
    image: grafana/grafana:11.3.0
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "3000:3000"
    depends_on: [prometheus]
    restart: unless-stopped

secrets:
  metrics_token:
    environment: GEARWATCH_METRICS_TOKEN

volumes:
  gearwatch-cache:
  postgres-data:
  redis-data:
  minio-data:
  prometheus-data:
  grafana-data:
