# colloidnav: distributed training in containers.
#
#   docker compose up -d --scale actor=4     # replay, learner, 4 actors, evaluator, monitoring
#   open http://127.0.0.1:3000                # Grafana (dashboard "colloidnav training")
#   docker compose logs -f learner            # one line per event
#   docker compose down                       # stop; `down -v` also deletes checkpoints
#
# Every setting has a default and is read from the environment (or a .env file beside this
# file): hyperparameters through COLLOIDNAV_SET="section.key=value;..." (see `colloidnav config`),
# the image through BASE_IMAGE / TORCH, host ports through *_PORT and PUBLISH_ADDR.
# A GPU learner: docker compose -f docker-compose.yml -f docker-compose.gpu.yml up -d

name: colloidnav

x-colloidnav-image: &colloidnav-image
  image: ${COLLOIDNAV_IMAGE:-colloidnav:latest}
  build:
    context: .
    network: host
    args:
      BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}
      TORCH: ${TORCH:-cpu}

x-colloidnav-env: &colloidnav-env
  PYTHONUNBUFFERED: "1"
  # Plain one-line-per-event logs: no progress bars or colour codes in `docker compose logs`.
  COLLOIDNAV_LOG_FORMAT: plain
  COLLOIDNAV_LOG_LEVEL: ${COLLOIDNAV_LOG_LEVEL:-info}
  COLLOIDNAV_METRICS_PORT: "9100"
  COLLOIDNAV_SET: ${COLLOIDNAV_SET:-}
  OMP_NUM_THREADS: ${OMP_NUM_THREADS:-1}

x-colloidnav-service: &colloidnav-service
  <<: *colloidnav-image
  restart: ${RESTART_POLICY:-unless-stopped}
  init: true
  stop_grace_period: 30s
  healthcheck:
    # Healthy once the service serves its metrics (it does so only after it is set up).
    test: ["CMD", "python", "-c",
           "import urllib.request as u; u.urlopen('http://127.0.0.1:9100/metrics', timeout=3)"]
    interval: 5s
    timeout: 4s
    retries: 6
    start_period: 120s
  logging:
    driver: json-file
    options: {max-size: "10m", max-file: "3"}

services:
  replay:
    <<: *colloidnav-service
    command: ["replay", "--bind", "tcp://0.0.0.0:5555", "--snapshot-dir", "/data/replay"]
    environment:
      <<: *colloidnav-env
    volumes:
      - replay-snapshots:/data/replay
    ports:
      # Actors on other machines connect here (set PUBLISH_ADDR=0.0.0.0 to allow them).
      - "${PUBLISH_ADDR:-127.0.0.1}:${REPLAY_PORT:-5555}:5555"

  learner:
    <<: *colloidnav-service
    command: ["learner", "--replay", "tcp://replay:5555", "--bind", "tcp://0.0.0.0:5556",
              "--checkpoint-dir", "/data/checkpoints", "--resume"]
    environment:
      <<: *colloidnav-env
    volumes:
      - checkpoints:/data/checkpoints
    ports:
      - "${PUBLISH_ADDR:-127.0.0.1}:${LEARNER_PORT:-5556}:5556"
    depends_on:
      replay:
        condition: service_healthy

  actor:
    <<: *colloidnav-service
    # Scalable: `--scale actor=N`. No host ports, so replicas never clash; Prometheus finds
    # each replica through DNS. The actor id comes from the container's hostname.
    command: ["actor", "--replay", "tcp://replay:5555", "--learner", "tcp://learner:5556"]
    environment:
      <<: *colloidnav-env
    deploy:
      replicas: ${ACTORS:-2}
    depends_on:
      replay:
        condition: service_healthy
      learner:
        condition: service_healthy

  evaluator:
    <<: *colloidnav-service
    command: ["evaluator", "--learner", "tcp://learner:5556", "--run-dir", "/data/run"]
    environment:
      <<: *colloidnav-env
    volumes:
      - run:/data/run
    depends_on:
      learner:
        condition: service_healthy

  prometheus:
    image: prom/prometheus:${PROMETHEUS_VERSION:-v2.53.0}
    command: ["--config.file=/etc/prometheus/prometheus.yml",
              "--storage.tsdb.path=/prometheus",
              "--storage.tsdb.retention.time=${PROMETHEUS_RETENTION:-15d}"]
    restart: ${RESTART_POLICY:-unless-stopped}
    volumes:
      - ./monitoring/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "${PUBLISH_ADDR:-127.0.0.1}:${PROMETHEUS_PORT:-9090}:9090"
    healthcheck:
      test: ["CMD-SHELL", "wget -q -O /dev/null http://127.0.0.1:9090/-/ready || exit 1"]
      interval: 5s
      timeout: 4s
      retries: 6
      start_period: 30s

  grafana:
    image: grafana/grafana:${GRAFANA_VERSION:-11.1.0}
    restart: ${RESTART_POLICY:-unless-stopped}
    environment:
      GF_SECURITY_ADMIN_USER: ${GRAFANA_ADMIN_USER:-admin}
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:-admin}
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/colloidnav.json
    volumes:
      - ./monitoring/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./monitoring/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "${PUBLISH_ADDR:-127.0.0.1}:${GRAFANA_PORT:-3000}:3000"
    depends_on:
      prometheus:
        condition: service_healthy
    healthcheck:
      test: ["CMD-SHELL", "wget -q -O /dev/null http://127.0.0.1:3000/api/health || exit 1"]
      interval: 10s
      timeout: 4s
      retries: 6
      start_period: 30s

volumes:
  checkpoints:
  replay-snapshots:
  run:
  prometheus-data:
  grafana-data:
