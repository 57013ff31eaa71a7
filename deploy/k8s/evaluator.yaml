# Evaluator: greedy episodes on the test maps with the newest weights; writes eval.jsonl.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: evaluator
  namespace: colloidnav
  labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: evaluator}
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/component: evaluator}
  template:
    metadata:
      labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: evaluator}
    spec:
      enableServiceLinks: false
      # No pod talks to the Kubernetes API: no service-account token in it.
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 1000
        runAsGroup: 1000
        fsGroup: 1000
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: evaluator
          image: colloidnav
          imagePullPolicy: IfNotPresent
          args: ["evaluator", "--learner", "tcp://learner:5556", "--run-dir", "/data/run"]
          envFrom: [{configMapRef: {name: colloidnav-env}}]
          ports:
            - {name: metrics, containerPort: 9100}
          readinessProbe:
            tcpSocket: {port: metrics}  # HTTPS needs a client certificate
            periodSeconds: 5
          resources:
            requests: {cpu: 500m, memory: 1Gi}
            limits: {cpu: "1", memory: 2Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: keys, mountPath: /etc/colloidnav/keys, readOnly: true}
            - {name: metrics-tls, mountPath: /etc/colloidnav/metrics-tls, readOnly: true}
            - {name: run, mountPath: /data/run}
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
              - {key: evaluator.key_secret, path: evaluator.key_secret}
              - {key: weights-server.key, path: weights-server.key}
        - name: run
          persistentVolumeClaim: {claimName: run}
        # The root file system is read-only: temporary files, and the caches colloidnav.env
        # points here (numba's kernels, matplotlib's, colloidnav's MDP plans).
        - name: tmp
          emptyDir: {sizeLimit: 1Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: evaluator
  namespace: colloidnav
spec:
  selector: {app.kubernetes.io/component: evaluator}
  ports:
    - {name: metrics, port: 9100, targetPort: metrics}
