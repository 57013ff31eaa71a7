# Prometheus for the cluster: static targets for the single-pod services, DNS discovery of the
# actor pods through the headless Service `actor`. kustomization.yaml makes it a ConfigMap.
global:
  scrape_interval: 5s
scrape_configs:
  - job_name: replay
    static_configs: [{targets: ["replay:9100"]}]
    relabel_configs: &run [{target_label: run, replacement: colloidnav}]
  - job_name: learner
    static_configs: [{targets: ["learner:9100"]}]
    relabel_configs: *run
  - job_name: evaluator
    static_configs: [{targets: ["evaluator:9100"]}]
    relabel_configs: *run
  - job_name: actor
    dns_sd_configs:
      - names: ["actor.colloidnav.svc.cluster.local"]
        type: A
        port: 9100
        refresh_interval: 10s
    relabel_configs: *run
