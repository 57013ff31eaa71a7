# Prometheus scrape configuration for the Swarm stack. In Swarm a service name resolves to
# one virtual IP; `tasks.<service>` resolves to every task (replica), which is what DNS
# discovery of the actors needs.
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
  - job_name: learner
    static_configs:
      - targets: ["learner:9100"]
    relabel_configs: *run
  - job_name: evaluator
    static_configs:
      - targets: ["evaluator:9100"]
    relabel_configs: *run
  - job_name: actor
    dns_sd_configs:
      - names: ["tasks.actor"]
        type: A
        port: 9100
        refresh_interval: 10s
    relabel_configs: *run
