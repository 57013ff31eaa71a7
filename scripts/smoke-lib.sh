# Shared by scripts/compose-smoke.sh and scripts/swarm-smoke.sh (sourced; needs $PY).

# The image build's pip uses the index that this machine's pip is configured with (PIP_* in
# the environment, else `pip config`), passed on as build arguments: only http(s) indexes,
# which a container can reach, and none with credentials (build arguments are kept in the
# image's history). Unset, pip's default index.
pip_config_value() {  # KEY (index-url | extra-index-url): http(s) URLs from pip's configuration
    "$PY" -m pip config list 2>/dev/null \
        | sed -n "s/^[^=]*\.$1='\(.*\)'\$/\1/p" | tr ' ' '\n' \
        | grep -E '^https?://' | grep -v '@' | tr '\n' ' ' | sed 's/ $//'
}
export_pip_index() {
    if "$PY" -m pip --version >/dev/null 2>&1; then
        PIP_INDEX_URL=${PIP_INDEX_URL:-$(pip_config_value index-url | cut -d' ' -f1)}
        PIP_EXTRA_INDEX_URL=${PIP_EXTRA_INDEX_URL:-$(pip_config_value extra-index-url)}
    fi
    export PIP_INDEX_URL=${PIP_INDEX_URL:-} PIP_EXTRA_INDEX_URL=${PIP_EXTRA_INDEX_URL:-}
}

# targets_up PORT ACTORS: every service scraped by the Prometheus on PORT (replay, learner,
# evaluator and exactly ACTORS actors), all up; prints the jobs' health either way.
targets_up() {
    "$PY" - "$1" "$2" <<'EOF'
import json, sys, urllib.request as u
port, actors = sys.argv[1], int(sys.argv[2])
try:
    data = json.load(u.urlopen(f"http://127.0.0.1:{port}/api/v1/targets?state=active", timeout=5))
except OSError as e:
    print(f"prometheus unreachable: {e}")
    sys.exit(1)
targets = data["data"]["activeTargets"]
jobs = {}
for t in targets:
    jobs.setdefault(t["labels"]["job"], []).append(t["health"])
print(" ".join(f"{j}={','.join(h)}" for j, h in sorted(jobs.items())))
want = {"replay": 1, "learner": 1, "evaluator": 1, "actor": actors}
good = all(len(jobs.get(j, [])) == n and set(jobs[j]) == {"up"} for j, n in want.items())
sys.exit(0 if good and len(targets) == sum(want.values()) else 1)
EOF
}

# prom_sum PORT SELECTOR: sum(SELECTOR) as the Prometheus on PORT last scraped it ("" when
# nothing matches). The services' metrics are HTTPS that only Prometheus's client
# certificate may read, so the smoke tests read them through Prometheus.
prom_sum() {
    "$PY" - "$1" "$2" <<'EOF'
import json, sys, urllib.parse, urllib.request as u
port, selector = sys.argv[1], sys.argv[2]
query = urllib.parse.urlencode({"query": f"sum({selector})"})
try:
    result = json.load(u.urlopen(f"http://127.0.0.1:{port}/api/v1/query?{query}", timeout=5))
    values = result["data"]["result"]
except (OSError, ValueError, KeyError):
    values = []
print(values[0]["value"][1] if values else "")
EOF
}

require_docker() {  # NAME: set up the engine where missing; exit 77 (skip) where none can run
    local rc=0
    timeout "$(left)" scripts/docker-setup.sh || rc=$?
    if [ "$rc" = 77 ]; then
        echo "SKIP: $1 smoke test: no Docker engine can run on this machine" >&2
        exit 77
    fi
    [ "$rc" = 0 ] || fail "scripts/docker-setup.sh exited $rc"
}
