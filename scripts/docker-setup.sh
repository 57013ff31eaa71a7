#!/usr/bin/env bash
# Idempotent set-up of a Docker engine, the Compose v2 plugin, a local Python 3.11 base image
# and the local torch wheel, for machines that have only the Docker client and no reachable
# image registry. Each step runs only if missing.
#
# Exit codes: 0 ready; 77 the engine cannot be installed or started here (callers skip);
# anything else is a failure of this script.
set -euo pipefail
cd "$(dirname "$0")/.."

BASE_IMAGE=${BASE_IMAGE:-local/python:3.11-bookworm}
TORCH_VERSION=${TORCH_VERSION:-2.13.0}
DOCKERD_LOG=${DOCKERD_LOG:-/tmp/dockerd.log}
PY=${PY:-.venv/bin/python}

log() { echo "docker-setup: $*" >&2; }
skip() { echo "SKIP: $*" >&2; exit 77; }

need_root() {
    [ "$(id -u)" = 0 ] || skip "$1 needs root (run as root or install it yourself)"
}

apt_updated=0
apt_install() {
    need_root "installing $*"
    if [ "$apt_updated" = 0 ]; then
        apt-get update -qq || skip "apt-get update failed"
        apt_updated=1
    fi
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null \
        || skip "apt-get install $* failed"
}

# 1. Engine and debootstrap from Debian.
if ! command -v dockerd >/dev/null; then
    log "installing docker.io"
    apt_install docker.io
fi

# 2. Compose v2 plugin, taken from Debian trixie through a private apt source list so the
#    system's own sources stay untouched.
if ! docker compose version >/dev/null 2>&1; then
    need_root "installing the compose plugin"
    log "installing the Compose v2 plugin from Debian trixie"
    uri=$(awk '/^URIs:/{print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null \
        || true)
    uri=${uri:-http://deb.debian.org/debian}
    d=$(mktemp -d)
    mkdir -p "$d/lists/partial"
    printf 'Types: deb\nURIs: %s\nSuites: trixie\nComponents: main\nSigned-By: %s\n' \
        "$uri" /usr/share/keyrings/debian-archive-keyring.gpg > "$d/trixie.sources"
    o=(-o Dir::Etc::SourceList=/dev/null -o "Dir::Etc::SourceParts=$d"
       -o "Dir::State::Lists=$d/lists")
    apt-get "${o[@]}" update -qq || skip "apt update for trixie failed"
    (cd "$d" && apt-get "${o[@]}" download docker-compose >/dev/null) \
        || skip "downloading docker-compose from trixie failed"
    dpkg-deb -x "$d"/docker-compose_*.deb "$d/x"
    install -D "$d/x/usr/libexec/docker/cli-plugins/docker-compose" \
        /usr/libexec/docker/cli-plugins/docker-compose
    rm -rf "$d"
fi
docker compose version >/dev/null 2>&1 || skip "docker compose plugin unusable"

# 3. Start the engine if it is not answering.
if ! docker info >/dev/null 2>&1; then
    need_root "starting dockerd"
    log "starting dockerd (log: $DOCKERD_LOG)"
    (setsid dockerd > "$DOCKERD_LOG" 2>&1 &)
    for _ in $(seq 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
    docker info >/dev/null 2>&1 \
        || skip "dockerd did not start; last log lines: $(tail -n 5 "$DOCKERD_LOG" | tr '\n' ' ')"
fi

# 4. Base image with Python 3.11 from Debian packages (no registry reachable here).
if ! docker image inspect "$BASE_IMAGE" >/dev/null 2>&1; then
    if docker pull -q python:3.11-slim >/dev/null 2>&1; then
        # A registry is reachable after all: the official image is the better base.
        docker tag python:3.11-slim "$BASE_IMAGE"
    else
        command -v debootstrap >/dev/null || apt_install debootstrap
        log "building $BASE_IMAGE with debootstrap (about a minute)"
        rootfs=$(mktemp -d /tmp/rootfs.XXXXXX)
        trap 'rm -rf "$rootfs"' EXIT
        debootstrap --variant=minbase \
            --include=python3,python3-venv,python3-pip,ca-certificates \
            bookworm "$rootfs" >/tmp/debootstrap.log 2>&1 \
            || { rm -rf "$rootfs"; echo "debootstrap failed, see /tmp/debootstrap.log" >&2; exit 1; }
        # This machine's CA bundle lets pip inside a build reach the index as the host does.
        cp /etc/ssl/certs/ca-certificates.crt "$rootfs/etc/ssl/certs/ca-certificates.crt"
        tar -C "$rootfs" -c . | docker import - "$BASE_IMAGE" >/dev/null
        rm -rf "$rootfs"
        trap - EXIT
    fi
fi

# 5. The host's CPU torch wheel, so the image build does not fetch a multi-GB CUDA build.
if ! ls wheels/torch-"$TORCH_VERSION"*.whl >/dev/null 2>&1; then
    log "copying torch==$TORCH_VERSION wheel into wheels/"
    mkdir -p wheels
    "$PY" -m pip download -q "torch==$TORCH_VERSION" --no-deps -d wheels/ \
        || log "no local torch wheel; the image will install torch from the CPU index"
fi

log "ready: $(docker compose version --short 2>/dev/null || true), base image $BASE_IMAGE"
