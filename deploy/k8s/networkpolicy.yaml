# Who may connect to whom, both ways. Nothing reaches a pod in the namespace unless a policy
# below lets it: the replay server (5555) only from the actors and the learner, the learner's
# weights (5556) only from the actors and the evaluator, every metrics port (9100) only from
# Prometheus, Prometheus (9090) only from Grafana. Grafana (3000) is open to whatever reaches
# its Service (an Ingress, a port-forward). The kubelet's probes and port-forwards come from
# the node, which NetworkPolicy always allows.
# Nor does a pod reach anything unless a policy lets it (egress): the actors only the replay
# server (5555) and the learner (5556), the learner only the replay server, the evaluator
# only the learner, Prometheus only the metrics ports (9100), Grafana only Prometheus (9090),
# and each of these the cluster's DNS (egress-dns); the replay server, which dials nothing,
# nothing at all. Replies on a connection a policy admits always pass. An init container or
# sidecar you add that needs the network (a registry, an object store, a log shipper) needs
# an egress rule of its own.
# Needs a network plugin that enforces NetworkPolicy (Calico, Cilium, ...); others ignore
# these objects.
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
  name: default-deny-egress
  namespace: colloidnav
spec:
  podSelector: {}
  policyTypes: [Egress]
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
---
# DNS, for every pod that dials a service by name, to the cluster's DNS server: the pods
# labelled k8s-app=kube-dns in kube-system, the label and namespace that CoreDNS and kube-dns
# carry in kubeadm, kind, minikube, k3s, GKE, EKS and AKS (the namespace label
# kubernetes.io/metadata.name is set by Kubernetes itself since 1.21). Where DNS runs
# elsewhere (OpenShift: namespace openshift-dns, port 5353; NodeLocal DNSCache: the node's
# link-local address, e.g. `- to: [{ipBlock: {cidr: 169.254.20.10/32}}]`), change `to`.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: egress-dns
  namespace: colloidnav
spec:
  podSelector:
    matchExpressions:
      - {key: app.kubernetes.io/name, operator: In, values: [colloidnav]}
      - {key: app.kubernetes.io/component, operator: In,
         values: [learner, actor, evaluator, prometheus, grafana]}
  policyTypes: [Egress]
  egress:
    - to:
        - namespaceSelector:
            matchLabels: {kubernetes.io/metadata.name: kube-system}
          podSelector:
            matchLabels: {k8s-app: kube-dns}
      ports: [{protocol: UDP, port: 53}, {protocol: TCP, port: 53}]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: egress-actor
  namespace: colloidnav
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: actor}
  policyTypes: [Egress]
  egress:
    - to:
        - podSelector:
            matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: replay}
      ports: [{protocol: TCP, port: 5555}]
    - to:
        - podSelector:
            matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: learner}
      ports: [{protocol: TCP, port: 5556}]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: egress-learner
  namespace: colloidnav
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: learner}
  policyTypes: [Egress]
  egress:
    - to:
        - podSelector:
            matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: replay}
      ports: [{protocol: TCP, port: 5555}]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: egress-evaluator
  namespace: colloidnav
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: evaluator}
  policyTypes: [Egress]
  egress:
    - to:
        - podSelector:
            matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: learner}
      ports: [{protocol: TCP, port: 5556}]
---
# Prometheus scrapes the services' metrics; it has no job for itself (a scrape of its own
# port would not leave the pod, which no policy governs).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: egress-prometheus
  namespace: colloidnav
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: prometheus}
  policyTypes: [Egress]
  egress:
    - to:
        - podSelector:
            matchExpressions:
              - {key: app.kubernetes.io/name, operator: In, values: [colloidnav]}
              - {key: app.kubernetes.io/component, operator: In,
                 values: [replay, learner, actor, evaluator]}
      ports: [{protocol: TCP, port: 9100}]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: egress-grafana
  namespace: colloidnav
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: grafana}
  policyTypes: [Egress]
  egress:
    - to:
        - podSelector:
            matchLabels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: prometheus}
      ports: [{protocol: TCP, port: 9090}]
