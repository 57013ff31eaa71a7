# Grafana with the Prometheus datasource and the colloidnav dashboard provisioned from
# generated ConfigMaps (kustomization.yaml). No anonymous access; the admin password comes
# from the Secret grafana-admin (key: password), which you create:
#   kubectl -n colloidnav create secret generic grafana-admin \
#       --from-literal=password="$(openssl rand -base64 24)"
#   kubectl -n colloidnav port-forward svc/grafana 3000
# Its own state (users, preferences) is in an emptyDir at /var/lib/grafana (GF_PATHS_DATA's
# default): everything else is provisioned. The root file system is read-only.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: grafana
  namespace: colloidnav
  labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: grafana}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/component: grafana}
  template:
    metadata:
      labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: grafana}
    spec:
      enableServiceLinks: false
      # No pod talks to the Kubernetes API: no service-account token in it.
      automountServiceAccountToken: false
      securityContext:
        # The official image's user.
        runAsNonRoot: true
        runAsUser: 472
        runAsGroup: 472
        fsGroup: 472
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: grafana
          image: grafana/grafana:11.1.0@sha256:079600c9517b678c10cda6006b4487d3174512fd4c6cface37df7822756ed7a5
          env:
            - {name: GF_SECURITY_ADMIN_USER, value: admin}
            - name: GF_SECURITY_ADMIN_PASSWORD
              valueFrom:
                secretKeyRef: {name: grafana-admin, key: password}
            - {name: GF_AUTH_ANONYMOUS_ENABLED, value: "false"}
            - {name: GF_USERS_ALLOW_SIGN_UP, value: "false"}
            - name: GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH
              value: /var/lib/grafana/dashboards/colloidnav.json
            # Logs to stdout only (`kubectl logs`): no log files on the read-only root.
            - {name: GF_LOG_MODE, value: console}
            # Egress is denied but to Prometheus (networkpolicy.yaml): no calls to grafana.com.
            - {name: GF_ANALYTICS_REPORTING_ENABLED, value: "false"}
            - {name: GF_ANALYTICS_CHECK_FOR_UPDATES, value: "false"}
            - {name: GF_ANALYTICS_CHECK_FOR_PLUGIN_UPDATES, value: "false"}
          ports:
            - {name: http, containerPort: 3000}
          readinessProbe:
            httpGet: {path: /api/health, port: http}
          livenessProbe:
            httpGet: {path: /api/health, port: http}
            initialDelaySeconds: 60
            periodSeconds: 15
          resources:
            requests: {cpu: 100m, memory: 256Mi}
            limits: {cpu: 500m, memory: 512Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: data, mountPath: /var/lib/grafana}
            - {name: datasources, mountPath: /etc/grafana/provisioning/datasources}
            - {name: dashboard-provider, mountPath: /etc/grafana/provisioning/dashboards}
            - {name: dashboards, mountPath: /var/lib/grafana/dashboards}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: data
          emptyDir: {}
        - name: datasources
          configMap: {name: grafana-datasources}
        - name: dashboard-provider
          configMap: {name: grafana-dashboard-provider}
        - name: dashboards
          configMap: {name: grafana-dashboards}
        # The root file system is read-only: its state is in `data`, temporary files here.
        - name: tmp
          emptyDir: {sizeLimit: 1Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: grafana
  namespace: colloidnav
spec:
  selector: {app.kubernetes.io/component: grafana}
  ports:
    - {name: http, port: 3000, targetPort: http}
