# kubectl apply -k deploy/k8s     (then: kubectl -n colloidnav scale deployment/actor --replicas=16)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: colloidnav
resources:
  - namespace.yaml
  - config.yaml
  - volumes.yaml
  - replay.yaml
  - learner.yaml
  - actor.yaml
  - evaluator.yaml
  - prometheus.yaml
# Point every service at your registry's copy of the image:
images:
  - name: colloidnav
    newName: colloidnav
    newTag: latest
