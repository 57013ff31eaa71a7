# kubectl apply -k deploy/k8s     (then: kubectl -n colloidnav scale deployment/actor --replicas=16)
# Two Secrets are yours to create (there is no default for either); the pods that need them
# start once they exist. Grafana's admin password:
#   kubectl -n colloidnav create secret generic grafana-admin \
#       --from-literal=password="$(openssl rand -base64 24)"
# The key set the services talk CURVE with (each pod mounts only its own files of it):
#   colloidnav keys --out keys
#   kubectl -n colloidnav create secret generic colloidnav-keys --from-file=keys/
# and its metrics certificates (HTTPS with client certificates; not the CA's key):
#   kubectl -n colloidnav create secret generic colloidnav-metrics-tls --from-file=keys/metrics/
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: colloidnav
resources:
  - namespace.yaml
  - volumes.yaml
  - replay.yaml
  - learner.yaml
  - actor.yaml
  - evaluator.yaml
  - prometheus.yaml
  - grafana.yaml
  - networkpolicy.yaml
# ConfigMaps from files: a changed file gets a new name (a hash suffix), and the Deployments
# that use it roll out by themselves on the next `kubectl apply -k`.
configMapGenerator:
  # The environment of every colloidnav container; hyperparameters in COLLOIDNAV_SET as
  # "section.key=value;..." (`colloidnav config` lists them).
  - name: colloidnav-env
    envs: [colloidnav.env]
  - name: prometheus-config
    files: [prometheus.yml]
  - name: grafana-datasources
    files: [grafana/datasources.yml]
  - name: grafana-dashboard-provider
    files: [grafana/dashboards.yml]
  # A copy of monitoring/grafana/dashboards/colloidnav.json (kustomize reads no file outside
  # this folder); tests/test_compose_files.py checks that the two are the same.
  - name: grafana-dashboards
    files: [grafana/colloidnav.json]
# Point every service at your registry's copy of the image:
images:
  - name: colloidnav
    newName: colloidnav
    newTag: latest
