# Load every dashboard JSON mounted at /var/lib/grafana/dashboards (the grafana-dashboards
# ConfigMap).
apiVersion: 1
providers:
  - name: colloidnav
    folder: colloidnav
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards
