# Prometheus for the cluster: static targets for the single-pod services, DNS discovery of the
# actor pods through the headless Service `actor`. Reach it with
# `kubectl -n colloidnav port-forward svc/prometheus 9090`.
apiVersion: v1
kind: ConfigMap
metadata:
  name: prometheus-config
  namespace: colloidnav
data:
  prometheus.yml: |
    global:
      scrape_interval: 5s
    scrape_configs:
      - job_name: replay
        static_configs: [{targets: ["replay:9100"]}]
      - job_name: learner
        static_configs: [{targets: ["learner:9100"]}]
      - job_name: evaluator
        static_configs: [{targets: ["evaluator:9100"]}]
      - job_name: actor
        dns_sd_configs:
          - names: ["actor.colloidnav.svc.cluster.local"]
            type: A
            port: 9100
            refresh_interval: 10s
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: prometheus
  namespace: colloidnav
  labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: prometheus}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/component: prometheus}
  template:
    metadata:
      labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: prometheus}
    spec:
      containers:
        - name: prometheus
          image: prom/prometheus:v2.53.0
          args: ["--config.file=/etc/prometheus/prometheus.yml",
                 "--storage.tsdb.path=/prometheus"]
          ports:
            - {name: http, containerPort: 9090}
          readinessProbe:
            httpGet: {path: /-/ready, port: http}
          volumeMounts:
            - {name: config, mountPath: /etc/prometheus}
            - {name: data, mountPath: /prometheus}
      volumes:
        - name: config
          configMap: {name: prometheus-config}
        - name: data
          emptyDir: {}
---
apiVersion: v1
kind: Service
metadata:
  name: prometheus
  namespace: colloidnav
spec:
  selector: {app.kubernetes.io/component: prometheus}
  ports:
    - {name: http, port: 9090, targetPort: http}
