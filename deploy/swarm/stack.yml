# colloidnav on Docker Swarm: the same services as docker-compose.yml, across machines.
#
#   colloidnav keys --out keys                # the key set, once (or: docker compose run --rm keys)
#   docker stack deploy -c deploy/swarm/stack.yml colloidnav
#   docker service scale colloidnav_actor=16
#   docker stack rm colloidnav
#
# COLLOIDNAV_IMAGE must name an image every node can pull (push it to your registry first);
# on a one-node swarm the locally built colloidnav:latest is used as it is. Replay and learner
# keep state in node-local volumes, so they are pinned to manager nodes (change the
# constraints to a labelled node if you like); actors and the evaluator go anywhere.
# Services use DNS round robin (endpoint_mode: dnsrr) rather than a virtual IP: ZeroMQ keeps
# long-lived connections, Prometheus needs each task's own address, and it works where the
# kernel lacks IPVS. Ports are therefore published in host mode, on the node of the task.
# The services talk CURVE-encrypted: the key set's files (COLLOIDNAV_KEYS_DIR, default ./keys
# beside docker-compose.yml) become swarm secrets, each service given only its own; the metrics
# are HTTPS with client certificates (the set's metrics/ folder), Prometheus's alone.
# Every service has CPU and memory limits, with docker-compose.yml's variables and defaults
# (REPLAY_CPUS, REPLAY_MEMORY, ...). Reservations, the share the scheduler sets aside on a
# node, are off by default (0), so that a one-node swarm on a small machine schedules every
# task; set *_RESERVED_CPUS / *_RESERVED_MEMORY (Kubernetes requests, deploy/k8s, are a
# guide) on a shared swarm. A task whose reservations no node has left stays pending, and a
# reservation above its limit fails to start.
version: "3.8"

x-env: &env
  PYTHONUNBUFFERED: "1"
  COLLOIDNAV_LOG_FORMAT: plain
  COLLOIDNAV_LOG_LEVEL: ${COLLOIDNAV_LOG_LEVEL:-info}
  COLLOIDNAV_METRICS_PORT: "9100"
  # Prometheus scrapes every task: the metrics bind every interface, HTTPS admitting only the
  # client certificate Prometheus holds (--metrics-tls: the metrics secrets below).
  COLLOIDNAV_METRICS_ADDR: 0.0.0.0
  COLLOIDNAV_METRICS_TLS: /run/secrets/metrics
  COLLOIDNAV_KEYS: /run/secrets
  COLLOIDNAV_SET: ${COLLOIDNAV_SET:-}
  OMP_NUM_THREADS: ${OMP_NUM_THREADS:-1}

x-healthcheck: &healthcheck
  # The metrics port accepts connections (reading it takes Prometheus's client certificate).
  test: ["CMD", "python", "-c",
         "import socket; socket.create_connection(('127.0.0.1', 9100), 3).close()"]
  interval: 5s
  timeout: 4s
  retries: 6
  start_period: 120s

# A key file as the image's user (1000) reads it.
x-secret: &secret {uid: "1000", gid: "1000", mode: 0400}
# Prometheus's files, as its image's user (nobody) reads them.
x-prometheus-secret: &prometheus-secret {uid: "65534", gid: "65534", mode: 0400}
# Every service's metrics endpoint: the CA, its certificate and key (the key set's metrics/).
x-metrics-server:
  - &metrics-ca {<<: *secret, source: metrics-ca.crt, target: /run/secrets/metrics/ca.crt}
  - &metrics-server-crt {<<: *secret, source: metrics-server.crt,
                         target: /run/secrets/metrics/server.crt}
  - &metrics-server-key {<<: *secret, source: metrics-server.key,
                         target: /run/secrets/metrics/server.key}

x-restart: &restart
  condition: any
  delay: 5s

services:
  replay:
    image: ${COLLOIDNAV_IMAGE:-colloidnav:latest}
    command: ["replay", "--bind", "tcp://0.0.0.0:5555", "--snapshot-dir", "/data/replay"]
    environment: *env
    secrets:
      - {<<: *secret, source: replay-server.key_secret}
      - {<<: *secret, source: actor.key}
      - {<<: *secret, source: learner.key}
      - {<<: *secret, source: evaluator.key}
      - *metrics-ca
      - *metrics-server-crt
      - *metrics-server-key
    healthcheck: *healthcheck
    volumes:
      - replay-snapshots:/data/replay
    ports:
      # Actors outside the swarm join at MANAGER:5555 (host mode: on the node running replay).
      - target: 5555
        published: "${REPLAY_PORT:-5555}"
        mode: host
    networks: [colloidnav]
    # On SIGTERM it writes its last checkpoint (replay: its snapshot) before exiting; the
    # default 10 s would cut that short.
    stop_grace_period: ${STOP_GRACE_PERIOD:-120s}
    deploy:
      endpoint_mode: dnsrr
      replicas: 1
      placement:
        constraints: [node.role == manager]
      resources:
        # The buffer is in memory: raise REPLAY_MEMORY with replay.capacity.
        limits: {cpus: "${REPLAY_CPUS:-1}", memory: "${REPLAY_MEMORY:-6g}"}
        reservations: {cpus: "${REPLAY_RESERVED_CPUS:-0}",
                       memory: "${REPLAY_RESERVED_MEMORY:-0}"}
      restart_policy: *restart

  learner:
    image: ${COLLOIDNAV_IMAGE:-colloidnav:latest}
    command: ["learner", "--replay", "tcp://replay:5555", "--bind", "tcp://0.0.0.0:5556",
              "--checkpoint-dir", "/data/checkpoints", "--resume"]
    environment: *env
    secrets:
      - {<<: *secret, source: learner.key_secret}
      - {<<: *secret, source: replay-server.key}
      - {<<: *secret, source: weights-server.key_secret}
      - {<<: *secret, source: actor.key}
      - {<<: *secret, source: evaluator.key}
      - *metrics-ca
      - *metrics-server-crt
      - *metrics-server-key
    healthcheck: *healthcheck
    volumes:
      - checkpoints:/data/checkpoints
    ports:
      - target: 5556
        published: "${LEARNER_PORT:-5556}"
        mode: host
    networks: [colloidnav]
    # On SIGTERM it writes its last checkpoint (replay: its snapshot) before exiting; the
    # default 10 s would cut that short.
    stop_grace_period: ${STOP_GRACE_PERIOD:-120s}
    deploy:
      endpoint_mode: dnsrr
      replicas: 1
      placement:
        constraints: [node.role == manager]
      resources:
        limits: {cpus: "${LEARNER_CPUS:-2}", memory: "${LEARNER_MEMORY:-4g}"}
        reservations: {cpus: "${LEARNER_RESERVED_CPUS:-0}",
                       memory: "${LEARNER_RESERVED_MEMORY:-0}"}
      restart_policy: *restart

  actor:
    image: ${COLLOIDNAV_IMAGE:-colloidnav:latest}
    command: ["actor", "--replay", "tcp://replay:5555", "--learner", "tcp://learner:5556"]
    environment: *env
    secrets:
      - {<<: *secret, source: actor.key_secret}
      - {<<: *secret, source: replay-server.key}
      - {<<: *secret, source: weights-server.key}
      - *metrics-ca
      - *metrics-server-crt
      - *metrics-server-key
    healthcheck: *healthcheck
    networks: [colloidnav]
    deploy:
      endpoint_mode: dnsrr
      replicas: ${ACTORS:-4}
      resources:
        limits: {cpus: "${ACTOR_CPUS:-1}", memory: "${ACTOR_MEMORY:-2g}"}
        reservations: {cpus: "${ACTOR_RESERVED_CPUS:-0}",
                       memory: "${ACTOR_RESERVED_MEMORY:-0}"}
      restart_policy: *restart

  evaluator:
    image: ${COLLOIDNAV_IMAGE:-colloidnav:latest}
    command: ["evaluator", "--learner", "tcp://learner:5556", "--run-dir", "/data/run"]
    environment: *env
    secrets:
      - {<<: *secret, source: evaluator.key_secret}
      - {<<: *secret, source: weights-server.key}
      - *metrics-ca
      - *metrics-server-crt
      - *metrics-server-key
    healthcheck: *healthcheck
    volumes:
      - run:/data/run
    networks: [colloidnav]
    deploy:
      endpoint_mode: dnsrr
      replicas: 1
      resources:
        limits: {cpus: "${EVALUATOR_CPUS:-1}", memory: "${EVALUATOR_MEMORY:-2g}"}
        reservations: {cpus: "${EVALUATOR_RESERVED_CPUS:-0}",
                       memory: "${EVALUATOR_RESERVED_MEMORY:-0}"}
      restart_policy: *restart

  prometheus:
    image: ${PROMETHEUS_IMAGE:-prom/prometheus:v2.53.0@sha256:075b1ba2c4ebb04bc3a6ab86c06ec8d8099f8fda1c96ef6d104d9bb1def1d8bc}
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus"]
    configs:
      - source: prometheus
        target: /etc/prometheus/prometheus.yml
    # The client certificate it scrapes the services' HTTPS endpoints with.
    secrets:
      - {<<: *prometheus-secret, source: metrics-ca.crt, target: /run/secrets/metrics/ca.crt}
      - {<<: *prometheus-secret, source: metrics-client.crt,
         target: /run/secrets/metrics/client.crt}
      - {<<: *prometheus-secret, source: metrics-client.key,
         target: /run/secrets/metrics/client.key}
    volumes:
      - prometheus-data:/prometheus
    ports:
      - target: 9090
        published: "${PROMETHEUS_PORT:-9090}"
        mode: host
    networks: [colloidnav]
    deploy:
      endpoint_mode: dnsrr
      replicas: 1
      placement:
        constraints: [node.role == manager]
      resources:
        limits: {cpus: "${PROMETHEUS_CPUS:-1}", memory: "${PROMETHEUS_MEMORY:-1g}"}
        reservations: {cpus: "${PROMETHEUS_RESERVED_CPUS:-0}",
                       memory: "${PROMETHEUS_RESERVED_MEMORY:-0}"}
      restart_policy: *restart

  grafana:
    image: ${GRAFANA_IMAGE:-grafana/grafana:11.1.0@sha256:079600c9517b678c10cda6006b4487d3174512fd4c6cface37df7822756ed7a5}
    environment:
      # No default: `docker stack deploy` refuses to run until it is set.
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:?set GRAFANA_ADMIN_PASSWORD}
      GF_AUTH_ANONYMOUS_ENABLED: "false"
      GF_USERS_ALLOW_SIGN_UP: "false"
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/colloidnav.json
    configs:
      - source: grafana-datasource
        target: /etc/grafana/provisioning/datasources/prometheus.yml
      - source: grafana-dashboards
        target: /etc/grafana/provisioning/dashboards/colloidnav.yml
      - source: grafana-dashboard
        target: /var/lib/grafana/dashboards/colloidnav.json
    ports:
      - target: 3000
        published: "${GRAFANA_PORT:-3000}"
        mode: host
    networks: [colloidnav]
    deploy:
      endpoint_mode: dnsrr
      replicas: ${GRAFANA_REPLICAS:-1}
      resources:
        limits: {cpus: "${GRAFANA_CPUS:-0.5}", memory: "${GRAFANA_MEMORY:-512m}"}
        reservations: {cpus: "${GRAFANA_RESERVED_CPUS:-0}",
                       memory: "${GRAFANA_RESERVED_MEMORY:-0}"}
      restart_policy: *restart

networks:
  colloidnav:
    driver: overlay
    # Attachable: `docker run --network colloidnav_colloidnav IMAGE actor ...` joins too.
    attachable: true

volumes:
  checkpoints:
  replay-snapshots:
  run:
  prometheus-data:

configs:
  prometheus:
    file: ./prometheus.yml
  grafana-datasource:
    file: ../../monitoring/grafana/provisioning/datasources/prometheus.yml
  grafana-dashboards:
    file: ../../monitoring/grafana/provisioning/dashboards/colloidnav.yml
  grafana-dashboard:
    file: ../../monitoring/grafana/dashboards/colloidnav.json

# The key set (`colloidnav keys --out keys`), read by `docker stack deploy` from
# COLLOIDNAV_KEYS_DIR (a path relative to this file, or absolute). A new key set needs a new
# deployment (`docker stack rm` first): swarm secrets cannot change in place.
secrets:
  replay-server.key: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/replay-server.key"}
  replay-server.key_secret: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/replay-server.key_secret"}
  weights-server.key: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/weights-server.key"}
  weights-server.key_secret: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/weights-server.key_secret"}
  actor.key: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/actor.key"}
  actor.key_secret: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/actor.key_secret"}
  learner.key: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/learner.key"}
  learner.key_secret: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/learner.key_secret"}
  evaluator.key: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/evaluator.key"}
  evaluator.key_secret: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/evaluator.key_secret"}
  # Its metrics/ folder: the services' endpoints (ca, server) and Prometheus (ca, client).
  metrics-ca.crt: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/metrics/ca.crt"}
  metrics-server.crt: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/metrics/server.crt"}
  metrics-server.key: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/metrics/server.key"}
  metrics-client.crt: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/metrics/client.crt"}
  metrics-client.key: {file: "${COLLOIDNAV_KEYS_DIR:-../../keys}/metrics/client.key"}
