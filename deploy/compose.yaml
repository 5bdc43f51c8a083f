# trunkplan on a Ray cluster behind a load balancer (README "Deploying: stateless API replicas"):
#
#   PostgreSQL ── api1 ─┐
#              └─ api2 ─┴─ nginx :8080  (the only published port)
#   api1/api2 ── ray-head ── ray-worker   (planner actors, warm per scene)
#
# Secrets (both required): deploy/secrets/ray_token (a Ray auth token: `openssl rand -hex 32`),
# deploy/secrets/postgres_password; TRUNKPLAN_API_TOKEN in the environment (the service refuses to
# listen beyond loopback without one). Start:
#
#   docker compose -f deploy/compose.yaml up -d --build
#   docker compose -f deploy/compose.yaml run --rm migrate      (only needed again after an upgrade)
#   curl localhost:8080/v1/health
#
# Scale planning by adding worker nodes (`--scale ray-worker=N`) and API replicas by adding services
# to the nginx upstream. Every node and client must run the same Ray and trunkplan version: the
# same image.

x-trunkplan: &trunkplan
  image: trunkplan:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  restart: unless-stopped
  # an init as PID 1 reaps orphans: a planning process killed for overrunning leaves its attempts'
  # children to it (they die with it, and someone must wait for them)
  init: true
  secrets: [ray_token, postgres_password]
  environment: &env
    RAY_AUTH_MODE: token
    RAY_AUTH_TOKEN_PATH: /run/secrets/ray_token
    RAY_USAGE_STATS_ENABLED: "0"

x-api: &api
  <<: *trunkplan
  depends_on:
    postgres: {condition: service_healthy}
    ray-head: {condition: service_healthy}
    migrate: {condition: service_completed_successfully}
  # the database URL is assembled from the password secret; plans run on the Ray cluster
  command: >-
    sh -c 'export TRUNKPLAN_DATABASE_URL="postgresql://trunkplan:$$(cat /run/secrets/postgres_password)@postgres:5432/trunkplan";
    exec trunkplan serve --host 0.0.0.0 --port 8000 --planner ray --ray-address ray-head:6379'
  environment:
    <<: *env
    TRUNKPLAN_API_TOKEN: ${TRUNKPLAN_API_TOKEN:?set TRUNKPLAN_API_TOKEN}
    # the replicas are reached only through nginx on this network: its X-Forwarded-For names the client
    TRUNKPLAN_FORWARDED_ALLOW_IPS: "*"
  healthcheck:
    test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8000/v1/health"]
    interval: 10s
    timeout: 3s
    retries: 6
    start_period: 60s

services:
  postgres:
    image: postgres:16
    restart: unless-stopped
    secrets: [postgres_password]
    environment:
      POSTGRES_USER: trunkplan
      POSTGRES_DB: trunkplan
      POSTGRES_PASSWORD_FILE: /run/secrets/postgres_password
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "trunkplan", "-d", "trunkplan"]
      interval: 5s
      timeout: 3s
      retries: 20

  migrate:  # the store's schema (Alembic), before any replica starts
    <<: *trunkplan
    restart: "no"
    depends_on:
      postgres: {condition: service_healthy}
    command: >-
      sh -c 'exec trunkplan db upgrade --database-url
      "postgresql://trunkplan:$$(cat /run/secrets/postgres_password)@postgres:5432/trunkplan"'

  ray-head:  # the GCS and one node's CPUs for planner actors; no dashboard. Like the worker, it finds its
    # own address on the compose network (--node-ip-address wants an IP address, not a service name)
    <<: *trunkplan
    shm_size: 1g  # Ray's object store lives in /dev/shm
    command: >-
      ray start --head --block --port 6379 --include-dashboard false --disable-usage-stats
    healthcheck:
      test: ["CMD", "ray", "status", "--address", "ray-head:6379"]
      interval: 5s
      timeout: 10s
      retries: 24

  ray-worker:
    <<: *trunkplan
    shm_size: 1g
    depends_on:
      ray-head: {condition: service_healthy}
    command: ray start --block --address ray-head:6379 --disable-usage-stats

  api1: *api
  api2: *api

  nginx:
    image: nginx:1.27
    restart: unless-stopped
    depends_on:
      api1: {condition: service_healthy}
      api2: {condition: service_healthy}
    volumes: ["./nginx.conf:/etc/nginx/nginx.conf:ro"]
    ports: ["8080:8080"]

secrets:
  ray_token:
    file: ./secrets/ray_token
  postgres_password:
    file: ./secrets/postgres_password

volumes:
  pgdata:
