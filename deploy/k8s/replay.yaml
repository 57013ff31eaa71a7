# Replay server: one pod (its buffer is in memory), reached by actors and the learner through
# the Service `replay`. Recreate: the snapshot volume is ReadWriteOnce.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: replay
  namespace: colloidnav
  labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: replay}
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/component: replay}
  template:
    metadata:
      labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: replay}
    spec:
      enableServiceLinks: false
      # No pod talks to the Kubernetes API: no service-account token in it.
      automountServiceAccountToken: false
      # On SIGTERM the service writes its last checkpoint/snapshot: give it the time.
      terminationGracePeriodSeconds: 120
      securityContext:
        runAsNonRoot: true
        runAsUser: 1000
        runAsGroup: 1000
        fsGroup: 1000
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: replay
          image: colloidnav
          imagePullPolicy: IfNotPresent
          args: ["replay", "--bind", "tcp://0.0.0.0:5555", "--snapshot-dir", "/data/replay"]
          envFrom: [{configMapRef: {name: colloidnav-env}}]
          ports:
            - {name: zmq, containerPort: 5555}
            - {name: metrics, containerPort: 9100}
          readinessProbe:
            tcpSocket: {port: metrics}  # HTTPS needs a client certificate
            periodSeconds: 5
          livenessProbe:
            tcpSocket: {port: metrics}  # HTTPS needs a client certificate
            initialDelaySeconds: 120
            periodSeconds: 10
          resources:
            requests: {cpu: "1", memory: 4Gi}
            # The buffer is in memory: raise the memory limit with replay.capacity.
            limits: {cpu: "2", memory: 6Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: keys, mountPath: /etc/colloidnav/keys, readOnly: true}
            - {name: metrics-tls, mountPath: /etc/colloidnav/metrics-tls, readOnly: true}
            - {name: snapshots, mountPath: /data/replay}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: metrics-tls
          # The metrics endpoint's certificate (HTTPS, client certificates required).
          secret:
            secretName: colloidnav-metrics-tls
            defaultMode: 0440
            items:
              - {key: ca.crt, path: ca.crt}
              - {key: server.crt, path: server.crt}
              - {key: server.key, path: server.key}
        - name: keys
          # Only this service's files of the key set (deploy/README.md: Keys).
          secret:
            secretName: colloidnav-keys
            defaultMode: 0440
            items:
              - {key: replay-server.key_secret, path: replay-server.key_secret}
              - {key: actor.key, path: actor.key}
              - {key: learner.key, path: learner.key}
              - {key: evaluator.key, path: evaluator.key}
        - name: snapshots
          persistentVolumeClaim: {claimName: replay-snapshots}
        # The root file system is read-only: temporary files, and the caches colloidnav.env
        # points here (numba's kernels, matplotlib's, colloidnav's MDP plans).
        - name: tmp
          emptyDir: {sizeLimit: 1Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: replay
  namespace: colloidnav
spec:
  # ClusterIP: actors inside the cluster. For actors on other machines make this a
  # LoadBalancer or NodePort (see deploy/README.md).
  selector: {app.kubernetes.io/component: replay}
  ports:
    - {name: zmq, port: 5555, targetPort: zmq}
    - {name: metrics, port: 9100, targetPort: metrics}
