# colloidnav: distributed training in containers.
#
#   cp .env.example .env                      # then set GRAFANA_ADMIN_PASSWORD in .env
#   docker compose run --rm keys              # the key set, into ./keys (once)
#   docker compose up -d --scale actor=4     # replay, learner, 4 actors, evaluator, monitoring
#   open http://127.0.0.1:3000                # Grafana (dashboard "colloidnav training")
#   docker compose logs -f learner            # one line per event
#   docker compose run --rm report            # the paper's report of this run, into ./reports
#   docker compose down                       # stop; `down -v` also deletes checkpoints
#
# Every setting is read from the environment or a .env file beside this file (.env.example
# lists them all). Every one has a default except GRAFANA_ADMIN_PASSWORD: hyperparameters
# through COLLOIDNAV_SET="section.key=value;..." (see `colloidnav config`), the image through
# BASE_IMAGE / TORCH, host ports through *_PORT, the address the ZeroMQ ports are published
# on through PUBLISH_ADDR and that of Prometheus and Grafana through MONITOR_ADDR (both
# loopback by default), CPU and memory limits through *_CPUS and *_MEMORY.
# The services talk CURVE-encrypted with the key set in COLLOIDNAV_KEYS_DIR (./keys), each
# given only its own files as secrets; `docker compose run --rm keys` makes the set. Their
# metrics are HTTPS with client certificates (the set's metrics/ folder): Prometheus alone
# holds the client certificate. PROMETHEUS_IMAGE and GRAFANA_IMAGE are pinned by digest.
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
      # The package index the image's pip uses: unset, pip's own default; set these (as for
      # pip itself) where packages come from another index.
      PIP_INDEX_URL: ${PIP_INDEX_URL:-}
      PIP_EXTRA_INDEX_URL: ${PIP_EXTRA_INDEX_URL:-}

x-colloidnav-env: &colloidnav-env
  PYTHONUNBUFFERED: "1"
  # Plain one-line-per-event logs: no progress bars or colour codes in `docker compose logs`.
  COLLOIDNAV_LOG_FORMAT: plain
  COLLOIDNAV_LOG_LEVEL: ${COLLOIDNAV_LOG_LEVEL:-info}
  COLLOIDNAV_METRICS_PORT: "9100"
  # Prometheus scrapes every container: the metrics bind every interface, HTTPS admitting
  # only the client certificate Prometheus holds (--metrics-tls: the secrets below).
  COLLOIDNAV_METRICS_ADDR: 0.0.0.0
  COLLOIDNAV_METRICS_TLS: /run/secrets/metrics
  # Each service's key files (its secrets below) are mounted here.
  COLLOIDNAV_KEYS: /run/secrets
  COLLOIDNAV_SET: ${COLLOIDNAV_SET:-}
  OMP_NUM_THREADS: ${OMP_NUM_THREADS:-1}

# Every service's metrics endpoint: the CA, its certificate and key (the key set's metrics/).
x-metrics-server:
  - &metrics-ca {source: metrics-ca.crt, target: /run/secrets/metrics/ca.crt}
  - &metrics-server-crt {source: metrics-server.crt, target: /run/secrets/metrics/server.crt}
  - &metrics-server-key {source: metrics-server.key, target: /run/secrets/metrics/server.key}

x-colloidnav-service: &colloidnav-service
  <<: *colloidnav-image
  restart: ${RESTART_POLICY:-unless-stopped}
  init: true
  stop_grace_period: 30s
  healthcheck:
    # Healthy once the service serves its metrics (it does so only after it is set up): the
    # port accepts connections (reading it takes the client certificate, Prometheus's alone).
    test: ["CMD", "python", "-c",
           "import socket; socket.create_connection(('127.0.0.1', 9100), 3).close()"]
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
    secrets: [replay-server.key_secret, actor.key, learner.key, evaluator.key,
              *metrics-ca, *metrics-server-crt, *metrics-server-key]
    volumes:
      - replay-snapshots:/data/replay
    ports:
      # Actors on other machines connect here (set PUBLISH_ADDR=0.0.0.0 to allow them).
      - "${PUBLISH_ADDR:-127.0.0.1}:${REPLAY_PORT:-5555}:5555"
    deploy:
      resources:
        # The buffer is in memory: raise REPLAY_MEMORY with replay.capacity.
        limits: {cpus: "${REPLAY_CPUS:-1}", memory: "${REPLAY_MEMORY:-6g}"}

  learner:
    <<: *colloidnav-service
    command: ["learner", "--replay", "tcp://replay:5555", "--bind", "tcp://0.0.0.0:5556",
              "--checkpoint-dir", "/data/checkpoints", "--resume"]
    environment:
      <<: *colloidnav-env
      # torch's intra-op threads: 1 on a CPU, where the actors need the other cores
      # (docker-compose.gpu.yml sets more).
      COLLOIDNAV_TORCH_THREADS: ${LEARNER_THREADS:-1}
    secrets: [learner.key_secret, replay-server.key, weights-server.key_secret, actor.key,
              evaluator.key, *metrics-ca, *metrics-server-crt, *metrics-server-key]
    volumes:
      - checkpoints:/data/checkpoints
    ports:
      - "${PUBLISH_ADDR:-127.0.0.1}:${LEARNER_PORT:-5556}:5556"
    deploy:
      resources:
        limits: {cpus: "${LEARNER_CPUS:-2}", memory: "${LEARNER_MEMORY:-4g}"}
    depends_on:
      replay:
        condition: service_healthy

  actor:
    <<: *colloidnav-service
    # Scalable: `--scale actor=N`. No host ports, so replicas never clash; Prometheus finds
    # each replica through DNS. Replica N (container <project>-actor-N) gets actor id N and
    # seed COLLOIDNAV_RUN_SEED * 10007 + N, so runs with the same run seed are reproducible.
    command: ["actor", "--replay", "tcp://replay:5555", "--learner", "tcp://learner:5556"]
    environment:
      <<: *colloidnav-env
      COLLOIDNAV_RUN_SEED: ${COLLOIDNAV_RUN_SEED:-0}
    secrets: [actor.key_secret, replay-server.key, weights-server.key,
              *metrics-ca, *metrics-server-crt, *metrics-server-key]
    deploy:
      replicas: ${ACTORS:-2}
      resources:
        limits: {cpus: "${ACTOR_CPUS:-1}", memory: "${ACTOR_MEMORY:-2g}"}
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
    secrets: [evaluator.key_secret, weights-server.key,
              *metrics-ca, *metrics-server-crt, *metrics-server-key]
    volumes:
      - run:/data/run
    deploy:
      resources:
        limits: {cpus: "${EVALUATOR_CPUS:-1}", memory: "${EVALUATOR_MEMORY:-2g}"}
    depends_on:
      learner:
        condition: service_healthy

  # The paper's report (`colloidnav report`) of this run: the newest checkpoint, and the
  # training curve from the evaluator's eval.jsonl, both read-only. Not started by `up`:
  #   mkdir -p reports && REPORT_USER="$(id -u):$(id -g)" docker compose run --rm report
  #   REPORT_ARGS="--quick --skip-mdp" ...     # a quick check of the plumbing (seconds)
  # It writes into REPORT_DIR (default ./reports) as REPORT_USER (default 1000:1000, the
  # image's user), who must be able to write there.
  report:
    <<: *colloidnav-image
    profiles: ["report"]
    user: "${REPORT_USER:-1000:1000}"
    # The checkpoints and eval.jsonl live in two volumes; `report --run` wants them in one
    # folder, so the run is assembled from links in /tmp first.
    entrypoint:
      - sh
      - -c
      - |
        if [ ! -w /data/reports ]; then
          echo "report: REPORT_DIR is not writable by uid $$(id -u): set REPORT_USER=uid:gid of its owner" >&2
          exit 1
        fi
        mkdir -p /tmp/run
        ln -sfn /data/checkpoints /tmp/run/checkpoints
        ln -sf /data/run/eval.jsonl /tmp/run/eval.jsonl
        exec colloidnav report --run /tmp/run --out /data/reports $$REPORT_ARGS
    environment:
      PYTHONUNBUFFERED: "1"
      REPORT_ARGS: ${REPORT_ARGS:-}
      MPLCONFIGDIR: /tmp/matplotlib
      OMP_NUM_THREADS: ${REPORT_CPUS:-2}
    volumes:
      - checkpoints:/data/checkpoints:ro
      - run:/data/run:ro
      - ${REPORT_DIR:-./reports}:/data/reports
    deploy:
      resources:
        limits: {cpus: "${REPORT_CPUS:-2}", memory: "${REPORT_MEMORY:-4g}"}

  # The key set (`colloidnav keys`) the services' secrets come from. Not started by `up`:
  #   docker compose run --rm keys            # into COLLOIDNAV_KEYS_DIR (default ./keys)
  #   docker compose run --rm keys --force    # a new set (then `up -d --force-recreate`)
  # It runs as root only to give the files to the image's user (1000), who reads them.
  keys:
    <<: *colloidnav-image
    profiles: ["keys"]
    user: "0:0"
    entrypoint: ["colloidnav", "keys", "--out", "/keys", "--owner", "1000:1000"]
    command: []
    volumes:
      - ${COLLOIDNAV_KEYS_DIR:-./keys}:/keys
    deploy:
      resources:
        limits: {cpus: "${KEYS_CPUS:-0.5}", memory: "${KEYS_MEMORY:-256m}"}

  prometheus:
    image: ${PROMETHEUS_IMAGE:-prom/prometheus:v2.53.0@sha256:075b1ba2c4ebb04bc3a6ab86c06ec8d8099f8fda1c96ef6d104d9bb1def1d8bc}
    command: ["--config.file=/etc/prometheus/prometheus.yml",
              "--storage.tsdb.path=/prometheus",
              "--storage.tsdb.retention.time=${PROMETHEUS_RETENTION:-15d}"]
    restart: ${RESTART_POLICY:-unless-stopped}
    volumes:
      - ./monitoring/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    # The client certificate it scrapes with. The files keep the key set's owner (1000, the
    # services' user) and mode (client.key: 0640), so the image's user (nobody) reads them
    # through the key set's group.
    secrets:
      - *metrics-ca
      - {source: metrics-client.crt, target: /run/secrets/metrics/client.crt}
      - {source: metrics-client.key, target: /run/secrets/metrics/client.key}
    group_add: ["1000"]
    ports:
      # Monitoring has its own address: opening the ZeroMQ ports does not open these.
      - "${MONITOR_ADDR:-127.0.0.1}:${PROMETHEUS_PORT:-9090}:9090"
    deploy:
      resources:
        limits: {cpus: "${PROMETHEUS_CPUS:-1}", memory: "${PROMETHEUS_MEMORY:-1g}"}
    healthcheck:
      test: ["CMD-SHELL", "wget -q -O /dev/null http://127.0.0.1:9090/-/ready || exit 1"]
      interval: 5s
      timeout: 4s
      retries: 6
      start_period: 30s

  grafana:
    image: ${GRAFANA_IMAGE:-grafana/grafana:11.1.0@sha256:079600c9517b678c10cda6006b4487d3174512fd4c6cface37df7822756ed7a5}
    restart: ${RESTART_POLICY:-unless-stopped}
    environment:
      GF_SECURITY_ADMIN_USER: ${GRAFANA_ADMIN_USER:-admin}
      # No default: compose refuses to start until it is set (in .env, see .env.example).
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:?set GRAFANA_ADMIN_PASSWORD (see .env.example)}
      GF_AUTH_ANONYMOUS_ENABLED: "false"
      GF_USERS_ALLOW_SIGN_UP: "false"
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/colloidnav.json
    volumes:
      - ./monitoring/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./monitoring/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "${MONITOR_ADDR:-127.0.0.1}:${GRAFANA_PORT:-3000}:3000"
    deploy:
      resources:
        limits: {cpus: "${GRAFANA_CPUS:-0.5}", memory: "${GRAFANA_MEMORY:-512m}"}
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

# The key set's files (docker compose run --rm keys); each service gets only its own.
secrets:
  replay-server.key: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/replay-server.key"}
  replay-server.key_secret: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/replay-server.key_secret"}
  weights-server.key: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/weights-server.key"}
  weights-server.key_secret: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/weights-server.key_secret"}
  actor.key: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/actor.key"}
  actor.key_secret: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/actor.key_secret"}
  learner.key: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/learner.key"}
  learner.key_secret: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/learner.key_secret"}
  evaluator.key: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/evaluator.key"}
  evaluator.key_secret: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/evaluator.key_secret"}
  # Its metrics/ folder: the services' endpoints (ca, server) and Prometheus (ca, client).
  metrics-ca.crt: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/metrics/ca.crt"}
  metrics-server.crt: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/metrics/server.crt"}
  metrics-server.key: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/metrics/server.key"}
  metrics-client.crt: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/metrics/client.crt"}
  metrics-client.key: {file: "${COLLOIDNAV_KEYS_DIR:-./keys}/metrics/client.key"}
