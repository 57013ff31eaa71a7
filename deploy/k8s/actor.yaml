# Actors: stateless and scalable (`kubectl -n colloidnav scale deployment/actor --replicas=N`).
# Each pod's name is its hostname, hence its actor id. The headless Service gives Prometheus
# one DNS A record per actor pod.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
  namespace: colloidnav
  labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: actor}
spec:
  replicas: 4
  selector:
    matchLabels: {app.kubernetes.io/component: actor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: colloidnav, app.kubernetes.io/component: actor}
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
        - name: actor
          image: colloidnav
          imagePullPolicy: IfNotPresent
          args: ["actor", "--replay", "tcp://replay:5555", "--learner", "tcp://learner:5556"]
          envFrom: [{configMapRef: {name: colloidnav-env}}]
          ports:
            - {name: metrics, containerPort: 9100}
          readinessProbe:
            tcpSocket: {port: metrics}  # HTTPS needs a client certificate
            periodSeconds: 5
          livenessProbe:
            tcpSocket: {port: metrics}  # HTTPS needs a client certificate
            initialDelaySeconds: 120
            periodSeconds: 10
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {cpu: "1", memory: 2Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: keys, mountPath: /etc/colloidnav/keys, readOnly: true}
            - {name: metrics-tls, mountPath: /etc/colloidnav/metrics-tls, readOnly: true}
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
              - {key: actor.key_secret, path: actor.key_secret}
              - {key: replay-server.key, path: replay-server.key}
              - {key: weights-server.key, path: weights-server.key}
        # The root file system is read-only: temporary files, and the caches colloidnav.env
        # points here (numba's kernels, matplotlib's, colloidnav's MDP plans).
        - name: tmp
          emptyDir: {sizeLimit: 1Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: actor
  namespace: colloidnav
spec:
  clusterIP: None
  selector: {app.kubernetes.io/component: actor}
  ports:
    - {name: metrics, port: 9100, targetPort: metrics}
