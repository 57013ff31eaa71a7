# Who may connect to whom. Nothing reaches a pod in the namespace unless a policy below lets
# it: the replay server (5555) only from the actors and the learner, the learner's weights
# (5556) only from the actors and the evaluator, every metrics port (9100) only from
# Prometheus, Prometheus (9090) only from Grafana. Grafana (3000) is open to whatever reaches
# its Service (an Ingress, a port-forward). The kubelet's probes and port-forwards come from
# the node, which NetworkPolicy always allows. Needs a network plugin that enforces
# NetworkPolicy (Calico, Cilium, ...); others ignore these objects.
#
# Actors outside the cluster (deploy/README.md) need a rule of their own in `replay` and
# `learner`, e.g. `- from: [{ipBlock: {cidr: 203.0.113.0/24}}]` with the port.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: default-deny-ingress
  namespace: colloidnav
spec:
  podSelector: {}
  policyTypes: [Ingress]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: replay
  namespace: colloidnav
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: replay}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchExpressions:
              - {key: app.kubernetes.io/name, operator: In, values: [colloidnav]}
              - {key: app.kubernetes.io/component, operator: In, values: [actor, learner]}
      ports: [{protocol: TCP, port: 5555}]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: learner
  namespace: colloidnav
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: learner}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchExpressions:
              - {key: app.kubernetes.io/name, operator: In, values: [colloidnav]}
              - {key: app.kubernetes.io/component, operator: In, values: [actor, evaluator]}
      ports: [{protocol: TCP, port: 5556}]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: metrics
  namespace: colloidnav
spec:
  podSelector:
    matchExpressions:
      - {key: app.kubernetes.io/name, operator: In, values: [colloidnav]}
      - {key: app.kubernetes.io/component, operator: In,
         values: [replay, learner, actor, evaluator]}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: prometheus}
      ports: [{protocol: TCP, port: 9100}]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: prometheus
  namespace: colloidnav
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: prometheus}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: grafana}
      ports: [{protocol: TCP, port: 9090}]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: grafana
  namespace: colloidnav
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: grafana}
  policyTypes: [Ingress]
  ingress:
    - ports: [{protocol: TCP, port: 3000}]
