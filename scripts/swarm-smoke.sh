#!/usr/bin/env bash
# End-to-end check of deploy/swarm/stack.yml on a one-node Docker Swarm:
#   set up the engine where missing (scripts/docker-setup.sh), build the images as
#   scripts/compose-smoke.sh does (the colloidnav image, Prometheus from Debian's package),
#   make a key set with the image (`colloidnav keys`, into a temporary COLLOIDNAV_KEYS_DIR,
#   whose files the stack's secrets read), `docker swarm init`, `docker stack deploy` the
#   stack with two actors and small settings,
#   wait until Prometheus reports every service's targets up (both actor tasks found as
#   tasks.actor, every endpoint HTTPS with client certificates) and the learner's updates
#   rise (read through Prometheus), run every dashboard query against that
#   Prometheus, then tear it all down: `docker stack rm`, the stack's volumes, and
#   `docker swarm leave --force`. The teardown runs whatever happened before it (a failed
#   step, Ctrl-C, a timeout). A node that is in a swarm already is used as it is and left in
#   it (only the test's stack is removed). It needs no .venv: any python3 will do.
# Exit: 0 all of that held; 77 "SKIP": no engine, or no swarm mode, can run here; 1 failed.
# Every wait is bounded: the checks stop at SWARM_SMOKE_TIMEOUT_S (default 420 s) and the
# teardown takes at most about 150 s more.
set -uo pipefail
cd "$(dirname "$0")/.."

T0=$(date +%s)
DEADLINE=$((T0 + ${SWARM_SMOKE_TIMEOUT_S:-420}))
STACK=${SWARM_SMOKE_STACK:-colloidnav-smoke}
PY=${PY:-python3}

export ACTORS=2
export BASE_IMAGE=${BASE_IMAGE:-local/python:3.11-bookworm}
export COLLOIDNAV_IMAGE=${COLLOIDNAV_IMAGE:-colloidnav:smoke}
export PROMETHEUS_IMAGE=${PROMETHEUS_IMAGE:-colloidnav-smoke/prometheus:local}
# Grafana has no image here (no registry): the service is deployed with no task. Its password
# must still be set, as for a real deployment.
export GRAFANA_REPLICAS=0
GRAFANA_ADMIN_PASSWORD=${GRAFANA_ADMIN_PASSWORD:-smoke-$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')}
export GRAFANA_ADMIN_PASSWORD
# A short grace period: nothing of this run is worth keeping, and teardown stays quick.
export STOP_GRACE_PERIOD=10s
# scripts/compose.smoke.toml's small settings (the stack has one environment for all).
SMALL="actor.num_envs=8;actor.chunk_size=64;actor.heartbeat_s=2.0;learner.batch_size=32"
SMALL+=";learner.publish_period=10;learner.checkpoint_interval_s=20.0;learner.prefetch=2"
SMALL+=";evaluator.interval_s=15.0;evaluator.episodes=2;evaluator.maps=FreeSpace"
SMALL+=";replay.min_size=256"
export COLLOIDNAV_SET="$SMALL${SMOKE_SET:+;$SMOKE_SET}"

log() { echo "swarm-smoke [$(( $(date +%s) - T0 ))s]: $*" >&2; }
fail() { log "FAIL: $*"; exit 1; }
left() { local n=$((DEADLINE - $(date +%s))); echo $(( n > 1 ? n : 1 )); }

free_port() {
    "$PY" -c 'import socket; s = socket.socket(); s.bind(("", 0)); print(s.getsockname()[1])'
}
# Swarm publishes host-mode ports on every address of the node: free ones, so nothing clashes.
REPLAY_PORT=$(free_port); LEARNER_PORT=$(free_port)
PROMETHEUS_PORT=$(free_port); GRAFANA_PORT=$(free_port)
export REPLAY_PORT LEARNER_PORT PROMETHEUS_PORT GRAFANA_PORT

# The image build uses this machine's pip index (scripts/smoke-lib.sh).
source scripts/smoke-lib.sh
export_pip_index

require_docker swarm

# Only the images: the build goes through compose, which knows how (scripts/compose.smoke.yml).
log "building images (the colloidnav image, Prometheus from Debian)"
timeout "$(left)" docker compose --ansi never -p "$STACK-build" -f docker-compose.yml \
    -f scripts/compose.smoke.yml build replay prometheus >/tmp/swarm-smoke-build.log 2>&1 \
    || { tail -n 30 /tmp/swarm-smoke-build.log >&2; fail "image build failed (log above)"; }

# The stack's key set, made with the image (its secrets read the files); the cleanup
# removes it.
COLLOIDNAV_KEYS_DIR=$(mktemp -d /tmp/swarm-smoke-keys.XXXXXX)
export COLLOIDNAV_KEYS_DIR
trap 'rm -rf "$COLLOIDNAV_KEYS_DIR"' EXIT  # until the full cleanup below takes over
log "making the key set (colloidnav keys, in the image) in $COLLOIDNAV_KEYS_DIR"
timeout 120 docker run --rm --user 0:0 -v "$COLLOIDNAV_KEYS_DIR:/keys" "$COLLOIDNAV_IMAGE" \
    keys --out /keys --force >/tmp/swarm-smoke-keys.log 2>&1 || {
    tail -n 20 /tmp/swarm-smoke-keys.log >&2; fail "could not make the key set"
}

swarm_state() { timeout 30 docker info --format '{{.Swarm.LocalNodeState}}' 2>/dev/null; }

initialised=0   # 1: this script made the swarm, so it leaves it
had_gwbridge=1  # 0: docker_gwbridge did not exist before the swarm was made here
deployed=0
ok=0
stack_containers() {
    timeout 30 docker ps -aq --filter "label=com.docker.stack.namespace=$STACK" 2>/dev/null
}
# Remove the stack (if deployed) and, once its containers are gone, its volumes (named
# STACK_<volume>). Returns 1 when something is left.
remove_stack() {
    local end left_over=0 volumes
    if timeout 30 docker stack ls --format '{{.Name}}' 2>/dev/null | grep -qx "$STACK"; then
        timeout 60 docker stack rm "$STACK" >/dev/null 2>&1 || left_over=1
    fi
    end=$(( $(date +%s) + 60 ))
    while [ -n "$(stack_containers)" ] && [ "$(date +%s)" -lt "$end" ]; do sleep 2; done
    [ -z "$(stack_containers)" ] || { log "containers of $STACK still there"; left_over=1; }
    volumes=$(timeout 30 docker volume ls -q 2>/dev/null | grep "^${STACK}_")
    if [ -n "$volumes" ]; then
        # shellcheck disable=SC2086
        timeout 60 docker volume rm $volumes >/dev/null 2>&1 \
            || { log "could not remove volumes: $(echo $volumes)"; left_over=1; }
    fi
    return "$left_over"
}
cleanup() {
    local rc=$? torn=1 end
    trap - EXIT
    trap '' INT TERM  # the teardown itself is bounded; let nothing cut it short
    if [ "$deployed" = 1 ]; then
        if [ "$ok" != 1 ]; then
            log "tasks and last log lines of every service:"
            timeout 30 docker stack ps --no-trunc "$STACK" >&2 2>&1 || true
            for svc in replay learner actor evaluator prometheus; do
                timeout 20 docker service logs --tail 15 "${STACK}_$svc" >&2 2>&1 || true
            done
        fi
        log "teardown: docker stack rm $STACK, then its volumes"
        remove_stack || torn=0
    fi
    if [ "$initialised" = 1 ]; then
        log "teardown: docker swarm leave --force"
        timeout 60 docker swarm leave --force >/dev/null 2>&1 || true
        [ "$(swarm_state)" = inactive ] || { log "this node is still in a swarm"; torn=0; }
        # `swarm init` made the bridge to the overlay networks, which leaving keeps.
        if [ "$had_gwbridge" = 0 ] && timeout 30 docker network inspect docker_gwbridge \
                >/dev/null 2>&1; then
            timeout 30 docker network rm docker_gwbridge >/dev/null 2>&1 \
                || { log "could not remove the network docker_gwbridge"; torn=0; }
        fi
    fi
    if [ "$torn" != 1 ]; then
        log "teardown incomplete (above)"
        [ "$rc" != 0 ] || rc=1
    fi
    rm -rf "$COLLOIDNAV_KEYS_DIR"
    [ "$rc" != 0 ] || log "PASS in $(( $(date +%s) - T0 ))s, teardown included"
    exit "$rc"
}
trap cleanup EXIT
trap 'fail "interrupted"' INT TERM

state=$(swarm_state)
case "$state" in
    active)
        log "this node is in a swarm already: deploying there, and leaving the swarm as it is"
        ;;
    inactive)
        log "docker swarm init"
        timeout 30 docker network inspect docker_gwbridge >/dev/null 2>&1 || had_gwbridge=0
        # Overlay subnets from a pool unlikely to clash with the machine's own networks.
        pool=(--default-addr-pool 10.213.0.0/16 --default-addr-pool-mask-length 24)
        if timeout 60 docker swarm init "${pool[@]}" >/tmp/swarm-smoke-init.log 2>&1; then
            initialised=1
        else
            # Several addresses and none chosen: advertise the first one.
            addr=$(hostname -I 2>/dev/null | awk '{print $1}')
            if [ -n "$addr" ] && timeout 60 docker swarm init --advertise-addr "$addr" \
                    "${pool[@]}" >>/tmp/swarm-smoke-init.log 2>&1; then
                initialised=1
            fi
        fi
        if [ "$initialised" != 1 ]; then
            tail -n 5 /tmp/swarm-smoke-init.log >&2
            [ "$(swarm_state)" = inactive ] || initialised=1  # half made: leave it again
            trap - EXIT
            rm -rf "$COLLOIDNAV_KEYS_DIR"
            [ "$initialised" != 1 ] || timeout 60 docker swarm leave --force >/dev/null 2>&1
            echo "SKIP: swarm smoke test: swarm mode cannot start on this engine" >&2
            exit 77
        fi
        ;;
    *)
        fail "unexpected swarm state '${state}' (docker info: Swarm.LocalNodeState)"
        ;;
esac

# Leftovers of an earlier, interrupted run (its stack, its volumes) would confuse the checks.
deployed=1
remove_stack || fail "could not remove what an earlier run of $STACK left"

log "docker stack deploy (replay, learner, $ACTORS actors, evaluator, Prometheus)"
timeout "$(left)" docker stack deploy --resolve-image never -c deploy/swarm/stack.yml "$STACK" \
    >/tmp/swarm-smoke-deploy.log 2>&1 \
    || { tail -n 20 /tmp/swarm-smoke-deploy.log >&2; fail "docker stack deploy failed"; }

# Wait up to $2 s (and the deadline) until the learner's updates exceed $1; set UPDATES to
# the value. It runs in this shell (no command substitution), so Ctrl-C or a TERM stops it
# within seconds. The updates are read through Prometheus (its job `learner`, whichever
# task Swarm runs), the one holder of the metrics client certificate.
UPDATES=""
wait_updates_above() {
    local floor=$1 v="" end=$(( $(date +%s) + $2 ))
    while [ "$(date +%s)" -lt "$end" ] && [ "$(date +%s)" -lt "$DEADLINE" ]; do
        v=$(prom_sum "$PROMETHEUS_PORT" 'colloidnav_learner_updates_total{job="learner"}')
        if [ -n "$v" ] && "$PY" -c "import sys; sys.exit(not float('$v') > float('$floor'))"; then
            UPDATES=$v; return 0
        fi
        sleep 3
    done
    log "learner updates stayed at '${v}' (needed > $floor; waited up to ${2}s or the deadline)"
    return 1
}

log "waiting for Prometheus to scrape every service ($ACTORS actors as tasks.actor)"
state="" end=$(( $(date +%s) + 240 ))
until state=$(targets_up "$PROMETHEUS_PORT" "$ACTORS"); do
    if [ "$(date +%s)" -ge "$end" ] || [ "$(date +%s)" -ge "$DEADLINE" ]; then
        fail "Prometheus targets: $state (wanted every target up, $ACTORS actors)"
    fi
    sleep 3
done
log "Prometheus targets: $state"

log "waiting for the learner to start updating"
wait_updates_above 0 240 || fail "learner never updated"
u1=$UPDATES
wait_updates_above "$u1" 60 || fail "learner updates did not rise"
u2=$UPDATES
log "training proceeds: learner updates $u1 -> $u2"

log "running every dashboard panel's query against Prometheus"
timeout "$(left)" "$PY" monitoring/dashboard.py --check "http://127.0.0.1:$PROMETHEUS_PORT" \
    --wait "$(( $(left) < 90 ? $(left) : 90 ))" || fail "a dashboard query returned no data"

ok=1
log "checks passed in $(( $(date +%s) - T0 ))s; tearing down"
