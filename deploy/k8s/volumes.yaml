# Learner checkpoints, replay snapshots and the evaluator's run output outlive the pods.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: checkpoints
  namespace: colloidnav
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests:
      storage: 2Gi
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: replay-snapshots
  namespace: colloidnav
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests:
      storage: 20Gi
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: run
  namespace: colloidnav
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests:
      storage: 1Gi
---
# Prometheus's time series outlive its pod.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: prometheus-data
  namespace: colloidnav
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests:
      storage: 10Gi
