# Learner: one pod; publishes weights on 5556 behind the Service `learner`. For a GPU, add
# `nvidia.com/gpu: 1` to resources.limits, use an image built with TORCH=cuda, set
# COLLOIDNAV_SET to include learner.device=cuda and COLLOIDNAV_TORCH_THREADS to 4 or so.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
  namespace: colloidnav
  labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: learner}
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/component: learner}
  template:
    metadata:
      labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: learner}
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
        - name: learner
          image: colloidnav
          imagePullPolicy: IfNotPresent
          args: ["learner", "--replay", "tcp://replay:5555", "--bind", "tcp://0.0.0.0:5556",
                 "--checkpoint-dir", "/data/checkpoints", "--resume"]
          envFrom: [{configMapRef: {name: colloidnav-env}}]
          env:
            # torch's intra-op threads (`--torch-threads`): more with a GPU or spare cores.
            - {name: COLLOIDNAV_TORCH_THREADS, value: "1"}
          ports:
            - {name: weights, containerPort: 5556}
            - {name: metrics, containerPort: 9100}
          readinessProbe:
            tcpSocket: {port: metrics}  # HTTPS needs a client certificate
            periodSeconds: 5
          livenessProbe:
            tcpSocket: {port: metrics}  # HTTPS needs a client certificate
            initialDelaySeconds: 120
            periodSeconds: 10
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: keys, mountPath: /etc/colloidnav/keys, readOnly: true}
            - {name: metrics-tls, mountPath: /etc/colloidnav/metrics-tls, readOnly: true}
            - {name: checkpoints, mountPath: /data/checkpoints}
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
              - {key: learner.key_secret, path: learner.key_secret}
              - {key: replay-server.key, path: replay-server.key}
              - {key: weights-server.key_secret, path: weights-server.key_secret}
              - {key: actor.key, path: actor.key}
              - {key: evaluator.key, path: evaluator.key}
        - name: checkpoints
          persistentVolumeClaim: {claimName: checkpoints}
        # The root file system is read-only: temporary files, and the caches colloidnav.env
        # points here (numba's kernels, matplotlib's, colloidnav's MDP plans).
        - name: tmp
          emptyDir: {sizeLimit: 1Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: learner
  namespace: colloidnav
spec:
  selector: {app.kubernetes.io/component: learner}
  ports:
    - {name: weights, port: 5556, targetPort: weights}
    - {name: metrics, port: 9100, targetPort: metrics}
