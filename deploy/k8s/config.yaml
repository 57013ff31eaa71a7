# Environment shared by every colloidnav container. Hyperparameters go in COLLOIDNAV_SET as
# "section.key=value;..." (`colloidnav config` lists them); edit, apply, then restart pods.
apiVersion: v1
kind: ConfigMap
metadata:
  name: colloidnav-env
  namespace: colloidnav
data:
  PYTHONUNBUFFERED: "1"
  COLLOIDNAV_LOG_FORMAT: plain
  COLLOIDNAV_LOG_LEVEL: info
  COLLOIDNAV_METRICS_PORT: "9100"
  COLLOIDNAV_SET: ""
  OMP_NUM_THREADS: "1"
