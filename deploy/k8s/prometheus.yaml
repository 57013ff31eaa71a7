# Prometheus for the cluster, configured by prometheus.yml (a generated ConfigMap, see
# kustomization.yaml); its data is on the PersistentVolumeClaim prometheus-data. It scrapes
# over HTTPS with the client certificate of the Secret colloidnav-metrics-tls. Reach it with
# `kubectl -n colloidnav port-forward svc/prometheus 9090`.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: prometheus
  namespace: colloidnav
  labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: prometheus}
spec:
  replicas: 1
  strategy: {type: Recreate}  # the data volume is ReadWriteOnce
  selector:
    matchLabels: {app.kubernetes.io/component: prometheus}
  template:
    metadata:
      labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: prometheus}
    spec:
      enableServiceLinks: false
      # No pod talks to the Kubernetes API: no service-account token in it.
      automountServiceAccountToken: false
      securityContext:
        # The official image's user (nobody).
        runAsNonRoot: true
        runAsUser: 65534
        runAsGroup: 65534
        fsGroup: 65534
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: prometheus
          image: prom/prometheus:v2.53.0@sha256:075b1ba2c4ebb04bc3a6ab86c06ec8d8099f8fda1c96ef6d104d9bb1def1d8bc
          args: ["--config.file=/etc/prometheus/prometheus.yml",
                 "--storage.tsdb.path=/prometheus", "--storage.tsdb.retention.time=15d"]
          ports:
            - {name: http, containerPort: 9090}
          readinessProbe:
            httpGet: {path: /-/ready, port: http}
          livenessProbe:
            httpGet: {path: /-/healthy, port: http}
            initialDelaySeconds: 30
            periodSeconds: 15
          resources:
            requests: {cpu: 250m, memory: 512Mi}
            limits: {cpu: "1", memory: 2Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: config, mountPath: /etc/prometheus}
            - {name: metrics-tls, mountPath: /etc/colloidnav/metrics-tls, readOnly: true}
            - {name: data, mountPath: /prometheus}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: metrics-tls
          # The client certificate it scrapes the services' HTTPS endpoints with.
          secret:
            secretName: colloidnav-metrics-tls
            defaultMode: 0440
            items:
              - {key: ca.crt, path: ca.crt}
              - {key: client.crt, path: client.crt}
              - {key: client.key, path: client.key}
        - name: config
          configMap: {name: prometheus-config}
        - name: data
          persistentVolumeClaim: {claimName: prometheus-data}
        # The root file system is read-only: its data is on the claim, anything else here.
        - name: tmp
          emptyDir: {sizeLimit: 1Gi}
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
