# Override used only by scripts/compose-smoke.sh on machines without a reachable registry:
# Prometheus is built locally from Debian's package (same entrypoint and paths as the official
# image) and Grafana, which has no Debian package, is left out. docker-compose.yml keeps the
# official images for users. Small settings make the services start learning quickly.
x-smoke-config: &smoke-config
  volumes:
    - ./scripts/compose.smoke.toml:/etc/colloidnav/smoke.toml:ro
  environment:
    COLLOIDNAV_CONFIG: /etc/colloidnav/smoke.toml

services:
  replay:
    environment:
      COLLOIDNAV_MIN_SIZE: "256"
  learner: *smoke-config
  actor: *smoke-config
  evaluator: *smoke-config
  prometheus:
    image: colloidnav-smoke/prometheus:local
    build:
      context: monitoring  # relative to the project directory (docker-compose.yml)
      dockerfile: prometheus.Dockerfile
      network: host
      args:
        BASE_IMAGE: ${BASE_IMAGE:-local/python:3.11-bookworm}
  grafana:
    # A profile nobody enables: `docker compose up` does not start the service.
    profiles: ["grafana"]
