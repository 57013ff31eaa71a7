"""Debian's real Prometheus against a live local run: every target up, every dashboard query
returns data. Needs the `prometheus` binary (scripts/install-prometheus.sh); skipped without it.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from collections.abc import Callable
from pathlib import Path

import pytest

PROMETHEUS = shutil.which("prometheus")
DASHBOARD = Path(__file__).parents[1] / "monitoring/grafana/dashboards/colloidnav.json"
GENERATOR = Path(__file__).parents[1] / "monitoring/dashboard.py"
HAND_ACTOR_ID = 7

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        PROMETHEUS is None,
        reason="no `prometheus` binary on PATH (install it with scripts/install-prometheus.sh)",
    ),
]

# Free space only, a short evaluator interval so success rates are published early.
SETTINGS = [
    "actor.maps=FreeSpace",
    "actor.map_weights=1.0",
    "evaluator.maps=FreeSpace",
    "evaluator.interval_s=5",
    "evaluator.episodes=8",
    "replay.min_size=1000",
    "actor.heartbeat_s=2",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def dashboard_queries(dash: dict) -> list[str]:
    """Every panel's PromQL as Grafana sends it with both variables at "All" (`.*`) and its
    interval variables at 30 s (monitoring/dashboard.py's own substitution)."""
    spec = importlib.util.spec_from_file_location("dashboard", GENERATOR)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    interval = {name: "30s" for name in module.INTERVALS}
    return [expr for _title, expr in module.panel_queries(dash, interval)]


def api(port: int, path: str, **params: str) -> dict:
    url = f"http://127.0.0.1:{port}{path}"
    if params:
        url += "?" + urllib.parse.urlencode(params)
    with urllib.request.urlopen(url, timeout=5) as resp:
        body = json.loads(resp.read())
    assert body["status"] == "success", body
    return body["data"]


def wait_until(
    predicate: Callable[[], object], timeout: float, what: str | Callable[[], str]
) -> None:
    """Poll until `predicate()` is truthy; on timeout fail with `what` (a call gives state)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if predicate():
                return
        except OSError:
            pass
        time.sleep(1.0)
    raise AssertionError(f"timed out after {timeout:.0f} s: {what() if callable(what) else what}")


def run_addresses(run_dir: Path) -> tuple[str, str]:
    """The replay and weight-broadcast addresses, as the launcher publishes them for joiners."""
    info = json.loads((run_dir / "run.json").read_text())
    return info["replay"], info["learner"]


def start(cmd: list[str], log: Path) -> subprocess.Popen:
    """A child whose output goes to a file (a pipe nobody reads would stall it once full)."""
    with open(log, "wb") as out:
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen | None, timeout: float) -> None:
    if proc is None:
        return
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def tail(log: Path) -> str:
    return log.read_text(errors="replace")[-3000:]


def test_prometheus_scrapes_every_target_and_answers_every_dashboard_query(tmp_path):
    run_dir = tmp_path / "run"
    train_cmd = [sys.executable, "-m", "colloidnav", "train", "--actors", "1",
                 "--duration", "240", "--run-dir", str(run_dir), "--seed", "1"]
    for item in SETTINGS:
        train_cmd += ["--set", item]
    logs = {name: tmp_path / f"{name}.log" for name in ("train", "actor", "prometheus")}
    train = start(train_cmd, logs["train"])
    actor = prometheus = None
    try:
        wait_until(lambda: run_addresses(run_dir), 60,
                   "actor-0 to log the replay and learner addresses")
        replay, learner = run_addresses(run_dir)
        # An actor started by hand after the run: it must be discovered through its heartbeat.
        actor = start(
            [sys.executable, "-m", "colloidnav", "actor", "--replay", replay,
             "--learner", learner, "--actor-id", str(HAND_ACTOR_ID),
             "--config", str(run_dir / "config.toml"), "--keys", str(run_dir / "keys")],
            logs["actor"],
        )

        config = subprocess.run(
            [sys.executable, "-m", "colloidnav", "prometheus-config",
             "--targets", str(run_dir / "prometheus" / "targets.json"),
             "--scrape-interval", "2s"],
            capture_output=True, text=True, check=True,
        ).stdout
        (tmp_path / "prometheus.yml").write_text(config)
        port = free_port()
        prometheus = start(
            [PROMETHEUS, f"--config.file={tmp_path / 'prometheus.yml'}",
             f"--storage.tsdb.path={tmp_path / 'tsdb'}",
             f"--web.listen-address=127.0.0.1:{port}"],
            logs["prometheus"],
        )
        wait_until(lambda: api(port, "/api/v1/status/buildinfo") is not None, 30,
                   "Prometheus to answer")

        expected = {"replay", "learner", "actor-0", "evaluator",
                    f"actor-{HAND_ACTOR_ID}"}
        targets: dict[str, dict] = {}

        def all_up() -> bool:
            active = api(port, "/api/v1/targets", state="active")["activeTargets"]
            targets.clear()
            targets.update({t["labels"].get("process", "?"): t for t in active})
            return expected <= set(targets) and all(t["health"] == "up" for t in active)

        def targets_state() -> str:
            state = "; ".join(f"{name}: {t['health']} {t.get('lastError', '')}".strip()
                              for name, t in sorted(targets.items()))
            return f"{state} (expected processes {sorted(expected)})"

        wait_until(all_up, 60, targets_state)
        assert {t["labels"]["service"] for t in targets.values()} == {
            "replay", "learner", "actor", "evaluator"}

        queries = sorted(set(dashboard_queries(json.loads(DASHBOARD.read_text()))))
        assert len(queries) >= 9
        empty: set[str] = set(queries)

        def all_answer() -> bool:
            for query in sorted(empty):
                if api(port, "/api/v1/query", query=query)["result"]:
                    empty.discard(query)
            return not empty

        # rate() needs two scrapes; success rates come with the evaluator's first evaluation.
        wait_until(all_answer, 60, lambda: f"no data for {sorted(empty)}")

        # The variables' own queries: every run label and every instance of the run.
        runs = api(port, "/api/v1/label/run/values", **{"match[]": "colloidnav_build_info"})
        assert runs == [run_dir.name], runs
        instances = api(port, "/api/v1/label/instance/values",
                        **{"match[]": f'colloidnav_build_info{{run=~"{run_dir.name}"}}'})
        assert len(instances) >= len(expected), instances

        def actor_ids() -> set[str]:
            query = "sum by (actor_id) (rate(colloidnav_actor_env_steps_total[1m]))"
            return {r["metric"].get("actor_id") for r in api(port, "/api/v1/query",
                                                             query=query)["result"]}

        # The hand-started actor's steps show in the per-actor panel once scraped twice.
        wait_until(lambda: str(HAND_ACTOR_ID) in actor_ids(), 30,
                   lambda: f"actor {HAND_ACTOR_ID} missing from steps/s by actor_id")
    finally:
        stop(prometheus, 20)
        stop(actor, 30)
        stop(train, 120)
    # Every process stopped cleanly on SIGTERM.
    assert train.returncode == 0, tail(logs["train"])
    assert actor.returncode == 0, tail(logs["actor"])
    assert prometheus.returncode == 0, tail(logs["prometheus"])


def test_prometheus_scrapes_a_tls_endpoint_with_the_generated_config(tmp_path):
    """The tls_config `colloidnav prometheus-config --metrics-tls` writes, read by the real
    Prometheus against a real HTTPS endpoint that requires its client certificate."""
    from prometheus_client import CollectorRegistry, Counter

    from colloidnav.common.metrics import serve_metrics
    from colloidnav.common.wire.metrics_certs import metrics_dir, server_context
    from colloidnav.services.cli import main

    assert main(["keys", "--out", str(tmp_path / "keys")]) == 0
    registry = CollectorRegistry()
    Counter("tls_probe", "scraped over TLS", registry=registry).inc()
    folder = metrics_dir(tmp_path / "keys")
    target = serve_metrics(0, registry, "127.0.0.1", tls=server_context(folder))
    targets = tmp_path / "targets.json"
    targets.write_text(json.dumps([{"targets": [f"127.0.0.1:{target}"],
                                    "labels": {"process": "tls"}}]))
    config = subprocess.run(
        [sys.executable, "-m", "colloidnav", "prometheus-config", "--targets", str(targets),
         "--scrape-interval", "1s", "--metrics-tls", str(folder)],
        capture_output=True, text=True, check=True).stdout
    (tmp_path / "prometheus.yml").write_text(config)
    port, log = free_port(), tmp_path / "prometheus.log"
    prometheus = start([PROMETHEUS, f"--config.file={tmp_path / 'prometheus.yml'}",
                        f"--storage.tsdb.path={tmp_path / 'tsdb'}",
                        f"--web.listen-address=127.0.0.1:{port}"], log)
    try:
        def up() -> list[dict]:
            return api(port, "/api/v1/targets", state="active")["activeTargets"]

        wait_until(lambda: [t for t in up() if t["health"] == "up"], 30,
                   lambda: f"the TLS target up: {up()}")
        wait_until(lambda: api(port, "/api/v1/query", query="tls_probe_total")["result"], 10,
                   "tls_probe_total in Prometheus")
        (sample,) = api(port, "/api/v1/query", query="tls_probe_total")["result"]
        assert sample["metric"]["process"] == "tls" and sample["value"][1] == "1"
    finally:
        stop(prometheus, 20)
    assert prometheus.returncode == 0, tail(log)
