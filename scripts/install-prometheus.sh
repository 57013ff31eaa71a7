#!/usr/bin/env bash
# Install Debian's `prometheus` binary for tests/test_prometheus.py, idempotently.
#
# The test runs its own Prometheus on a free loopback port, so the system service that the
# package would start (bound to :9090) is kept from starting, and stopped if it runs anyway.
set -euo pipefail

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then
        SUDO="sudo"
    else
        echo "install-prometheus: needs root (or sudo) to install the package" >&2
        exit 1
    fi
fi

if command -v prometheus >/dev/null 2>&1; then
    echo "install-prometheus: $(command -v prometheus) already installed"
else
    # policy-rc.d exit 101 tells invoke-rc.d not to start services during the install;
    # only ours is removed afterwards.
    POLICY=/usr/sbin/policy-rc.d
    OURS=""
    if [ ! -e "$POLICY" ]; then
        printf '#!/bin/sh\nexit 101\n' | $SUDO tee "$POLICY" >/dev/null
        $SUDO chmod +x "$POLICY"
        OURS=1
    fi
    trap 'if [ -n "$OURS" ]; then $SUDO rm -f "$POLICY"; fi' EXIT
    $SUDO apt-get update -qq
    $SUDO env DEBIAN_FRONTEND=noninteractive \
        apt-get install -y -qq --no-install-recommends prometheus
    echo "install-prometheus: installed $(prometheus --version 2>&1 | head -n 1)"
fi

# No system Prometheus may be left running (it would hold :9090 and scrape nothing of ours).
if command -v systemctl >/dev/null 2>&1 && [ -d /run/systemd/system ]; then
    $SUDO systemctl disable --now prometheus.service >/dev/null 2>&1 || true
elif [ -x /etc/init.d/prometheus ]; then
    $SUDO /etc/init.d/prometheus stop >/dev/null 2>&1 || true
fi
# Whatever still runs the packaged binary as the package's `prometheus` user is the service.
if id prometheus >/dev/null 2>&1; then
    for pid in $(pgrep -u prometheus -x prometheus || true); do
        echo "install-prometheus: stopping system prometheus (pid $pid)"
        $SUDO kill "$pid" || true
    done
fi
