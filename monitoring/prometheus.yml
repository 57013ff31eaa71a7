# Prometheus scrape configuration for docker-compose.yml. Every service serves /metrics on
# port 9100; actor replicas come and go (`--scale actor=N`), so they are found by DNS service
# discovery: Docker's embedded DNS answers the service name with one A record per replica.
# Every endpoint is HTTPS and admits only the key set's client certificate (its secrets in
# docker-compose.yml); each is checked under the one name its certificate carries.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: replay
    static_configs:
      - targets: ["replay:9100"]
    relabel_configs: &run  # the dashboard's `run` variable
      - target_label: run
        replacement: colloidnav
    scheme: https
    tls_config: &tls
      ca_file: /run/secrets/metrics/ca.crt
      cert_file: /run/secrets/metrics/client.crt
      key_file: /run/secrets/metrics/client.key
      server_name: colloidnav-metrics
      insecure_skip_verify: false
  - job_name: learner
    static_configs:
      - targets: ["learner:9100"]
    relabel_configs: *run
    scheme: https
    tls_config: *tls
  - job_name: evaluator
    static_configs:
      - targets: ["evaluator:9100"]
    relabel_configs: *run
    scheme: https
    tls_config: *tls
  - job_name: actor
    scheme: https
    tls_config: *tls
    dns_sd_configs:
      - names: ["actor"]
        type: A
        port: 9100
        refresh_interval: 10s
    relabel_configs: *run
