#!/usr/bin/env bash
# End-to-end check of docker-compose.yml on a real engine:
#   set up the engine where missing (scripts/docker-setup.sh), build the images, make a key
#   set (`docker compose run --rm keys`, into a temporary COLLOIDNAV_KEYS_DIR),
#   `docker compose up -d --scale actor=2` (every service CURVE with its own key files, its
#   metrics HTTPS with client certificates), wait until Prometheus reports every target up
#   (both actor replicas included) and the learner's updates rise (read through Prometheus,
#   the one holder of the metrics client certificate), stop one actor and see
#   training continue, run the `report` service (`colloidnav report --quick`) on the run's
#   volumes, run every Grafana dashboard panel's query against the stack's Prometheus (its
#   variables at "All"; each must return data, and its result count is printed), then
#   `docker compose down -v`. It needs no .venv: any python3 will do.
# Exit: 0 all of that held; 77 "SKIP": no engine can run here; 1 anything failed.
# Every wait is bounded; the whole run stays within SMOKE_TIMEOUT_S (default 900 s).
set -uo pipefail
cd "$(dirname "$0")/.."

T0=$(date +%s)
DEADLINE=$((T0 + ${SMOKE_TIMEOUT_S:-900}))
PROJECT=${SMOKE_PROJECT:-colloidnav-smoke}
ACTORS=2
UPDATES_METRIC=${SMOKE_UPDATES_METRIC:-colloidnav_learner_updates_total}
STEPS_METRIC=${SMOKE_STEPS_METRIC:-colloidnav_actor_env_steps_total}
PY=${PY:-python3}

export BASE_IMAGE=${BASE_IMAGE:-local/python:3.11-bookworm}
export COLLOIDNAV_IMAGE=${COLLOIDNAV_IMAGE:-colloidnav:smoke}
export PUBLISH_ADDR=127.0.0.1 MONITOR_ADDR=127.0.0.1
# Grafana is not started here (scripts/compose.smoke.yml), but compose wants its password set.
GRAFANA_ADMIN_PASSWORD=${GRAFANA_ADMIN_PASSWORD:-smoke-$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')}
export GRAFANA_ADMIN_PASSWORD
# Small settings come from scripts/compose.smoke.yml; SMOKE_SET adds config overrides.
export COLLOIDNAV_SET=${SMOKE_SET:-}

log() { echo "compose-smoke [$(( $(date +%s) - T0 ))s]: $*" >&2; }
fail() { log "FAIL: $*"; exit 1; }
left() { echo $((DEADLINE - $(date +%s))); }

free_port() {
    "$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}
# Host ports on loopback only, chosen free so that nothing else on this machine clashes.
PROMETHEUS_PORT=$(free_port); REPLAY_PORT=$(free_port); LEARNER_PORT=$(free_port)
export PROMETHEUS_PORT REPLAY_PORT LEARNER_PORT

# The image build uses this machine's pip index (scripts/smoke-lib.sh).
source scripts/smoke-lib.sh
export_pip_index

DC=(docker compose --ansi never -p "$PROJECT" -f docker-compose.yml -f scripts/compose.smoke.yml)
dc() { "${DC[@]}" "$@"; }

require_docker compose

# The services' key set: made below by the `keys` service, removed by the cleanup.
COLLOIDNAV_KEYS_DIR=$(mktemp -d /tmp/compose-smoke-keys.XXXXXX)
export COLLOIDNAV_KEYS_DIR

ok=0
cleanup() {
    if [ "$ok" != 1 ]; then
        log "last log lines of every service:"
        dc logs --no-color --tail 25 >&2 2>&1 || true
    fi
    timeout 120 "${DC[@]}" down -v --remove-orphans -t 5 >/dev/null 2>&1 || true
    rm -rf "$COLLOIDNAV_KEYS_DIR"
}
trap cleanup EXIT
trap 'fail "interrupted"' INT TERM

# Leftovers of an earlier, interrupted run would confuse the counts below.
timeout 120 "${DC[@]}" down -v --remove-orphans -t 5 >/dev/null 2>&1

log "building images (one colloidnav image for all four services, Prometheus from Debian)"
timeout "$(left)" "${DC[@]}" build replay prometheus >/tmp/compose-smoke-build.log 2>&1 \
    || { tail -n 30 /tmp/compose-smoke-build.log >&2; fail "image build failed (log above)"; }

log "docker compose run --rm keys (the key set, into $COLLOIDNAV_KEYS_DIR)"
timeout 120 "${DC[@]}" run --rm --no-deps keys >/tmp/compose-smoke-keys.log 2>&1 \
    || { tail -n 20 /tmp/compose-smoke-keys.log >&2; fail "the keys service failed"; }

log "docker compose up -d --scale actor=$ACTORS (waits for health checks)"
timeout "$(left)" "${DC[@]}" up -d --no-build --scale actor="$ACTORS" \
    >/tmp/compose-smoke-up.log 2>&1 \
    || { tail -n 20 /tmp/compose-smoke-up.log >&2; fail "docker compose up failed"; }

# Sum of every sample of METRIC that CONTAINER serves, as Prometheus last scraped it ("" if
# none): its job is the container's compose service, an actor replica's target its address.
metric_sum() {
    local service selector ip
    service=$(docker inspect -f '{{index .Config.Labels "com.docker.compose.service"}}' "$1" \
        2>/dev/null) || return 0
    selector="job=\"$service\""
    if [ "$service" = actor ]; then
        ip=$(docker inspect -f '{{range .NetworkSettings.Networks}}{{.IPAddress}}{{end}}' "$1")
        selector+=",instance=\"$ip:9100\""
    fi
    prom_sum "$PROMETHEUS_PORT" "$2{$selector}"
}

# Wait up to $3 s (and the deadline) until METRIC in CONTAINER exceeds $4; print the value.
wait_above() {
    local container=$1 metric=$2 budget=$3 floor=$4 v="" end=$(( $(date +%s) + $3 ))
    while [ "$(date +%s)" -lt "$end" ] && [ "$(left)" -gt 0 ]; do
        v=$(metric_sum "$container" "$metric")
        if [ -n "$v" ] && "$PY" -c "import sys; sys.exit(not float('$v') > float('$floor'))"; then
            echo "$v"; return 0
        fi
        sleep 3
    done
    log "$metric in $container stayed at '${v}' (needed > $floor within ${budget}s)"
    return 1
}

learner=$(dc ps -q learner)
[ -n "$learner" ] || fail "no learner container"
dc logs replay 2>&1 | grep -q "keys=curve" || fail "the replay server does not use the keys"

wait_targets() {
    local n=$1 budget=$2 state="" end=$(( $(date +%s) + $2 ))
    while [ "$(date +%s)" -lt "$end" ] && [ "$(left)" -gt 0 ]; do
        if state=$(targets_up "$PROMETHEUS_PORT" "$n"); then log "Prometheus targets: $state"; return 0; fi
        sleep 3
    done
    log "Prometheus targets after ${budget}s: $state (wanted every target up, $n actors)"
    return 1
}

log "waiting for Prometheus to report every target up ($ACTORS actors via DNS discovery)"
wait_targets "$ACTORS" 120 || fail "Prometheus did not see every target up"

log "waiting for the learner to start updating"
u1=$(wait_above "$learner" "$UPDATES_METRIC" 300 0) || fail "learner never updated"
u2=$(wait_above "$learner" "$UPDATES_METRIC" 60 "$u1") || fail "learner updates did not rise"
log "learner updates rising: $u1 -> $u2"

read -r -a actors <<< "$(dc ps -q actor | tr '\n' ' ')"
[ "${#actors[@]}" = "$ACTORS" ] || fail "expected $ACTORS actor containers, found ${#actors[@]}"
log "stopping actor container ${actors[0]:0:12}"
timeout 60 docker stop -t 10 "${actors[0]}" >/dev/null || fail "could not stop an actor"

u3=$(metric_sum "$learner" "$UPDATES_METRIC")
s3=$(metric_sum "${actors[1]}" "$STEPS_METRIC")
u4=$(wait_above "$learner" "$UPDATES_METRIC" 90 "${u3:-0}") \
    || fail "learner updates stopped after one actor stopped"
s4=$(wait_above "${actors[1]}" "$STEPS_METRIC" 60 "${s3:-0}") \
    || fail "the remaining actor stopped stepping"
log "training continues with one actor: updates $u3 -> $u4, remaining actor steps $s3 -> $s4"
wait_targets 1 60 || fail "Prometheus still lists the stopped actor"

# The paper's report of this run, from the learner's checkpoint volume and the evaluator's
# eval.jsonl, as a user would make it (quick sizes: this checks the plumbing).
report_dir=$(mktemp -d /tmp/compose-smoke-report.XXXXXX)
log "docker compose run --rm report (colloidnav report --quick) into $report_dir"
timeout "$(left)" env REPORT_DIR="$report_dir" REPORT_USER="$(id -u):$(id -g)" \
    REPORT_ARGS="--quick --skip-mdp --quiet" "${DC[@]}" run --rm --no-deps report \
    >/tmp/compose-smoke-report.log 2>&1 \
    || { tail -n 20 /tmp/compose-smoke-report.log >&2; fail "the report service failed"; }
"$PY" - "$report_dir" <<'EOF' || fail "the report lacks the run's checkpoint or training curve"
import json, pathlib, sys
out = pathlib.Path(sys.argv[1])
summary = json.loads((out / "summary.json").read_text())
assert (out / "report.md").stat().st_size > 0
checkpoint = (summary.get("provenance") or {}).get("checkpoint")
assert checkpoint and not summary["errors"], summary.get("errors")
assert "training" in summary["section_seconds"], sorted(summary["section_seconds"])
print(f"compose-smoke: report of {checkpoint} with its training curve", file=sys.stderr)
EOF
rm -rf "$report_dir"

# Every dashboard query, as Grafana sends it with both variables at "All", against the real
# Prometheus: each must return data (rate() needs two scrapes, success the first evaluation).
# Each query's result count is printed.
log "running every dashboard panel's query against Prometheus"
timeout "$(left)" "$PY" monitoring/dashboard.py --check "http://127.0.0.1:$PROMETHEUS_PORT" \
    --wait "$(( $(left) < 120 ? $(left) : 120 ))" || fail "a dashboard query returned no data"

ok=1
log "PASS in $(( $(date +%s) - T0 ))s"
