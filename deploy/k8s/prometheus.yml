# Prometheus for the cluster: static targets for the single-pod services, DNS discovery of the
# actor pods through the headless Service `actor`. kustomization.yaml makes it a ConfigMap.
# Every endpoint is HTTPS and admits only the client certificate of the Secret
# colloidnav-metrics-tls; each is checked under the one name its certificate carries.
global:
  scrape_interval: 5s
scrape_configs:
  - job_name: replay
    static_configs: [{targets: ["replay:9100"]}]
    relabel_configs: &run [{target_label: run, replacement: colloidnav}]
    scheme: https
    tls_config: &tls
      ca_file: /etc/colloidnav/metrics-tls/ca.crt
      cert_file: /etc/colloidnav/metrics-tls/client.crt
      key_file: /etc/colloidnav/metrics-tls/client.key
      server_name: colloidnav-metrics
      insecure_skip_verify: false
  - job_name: learner
    static_configs: [{targets: ["learner:9100"]}]
    relabel_configs: *run
    scheme: https
    tls_config: *tls
  - job_name: evaluator
    static_configs: [{targets: ["evaluator:9100"]}]
    relabel_configs: *run
    scheme: https
    tls_config: *tls
  - job_name: actor
    scheme: https
    tls_config: *tls
    dns_sd_configs:
      - names: ["actor.colloidnav.svc.cluster.local"]
        type: A
        port: 9100
        refresh_interval: 10s
    relabel_configs: *run
