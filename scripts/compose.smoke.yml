# Override used only by scripts/compose-smoke.sh on machines without a reachable registry:
# Prometheus is built locally from Debian's package (same entrypoint and paths as the official
# image) and Grafana, which has no Debian package, is left out. docker-compose.yml keeps the
# official images for users.
services:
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
