"""The deployment files a user runs: compose, GPU override, Swarm stack, Kubernetes, dashboard.

These parse the real files and check what `docker compose up`, `docker stack deploy` and
`kubectl apply -k` rely on; the smoke test (scripts/compose-smoke.sh) runs them for real.
"""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[1]
SERVICES = {"replay", "learner", "actor", "evaluator", "prometheus", "grafana"}
COLLOIDNAV = ("replay", "learner", "actor", "evaluator")
DASHBOARD = ROOT / "monitoring" / "grafana" / "dashboards" / "colloidnav.json"


def load(rel: str) -> dict:
    return yaml.safe_load((ROOT / rel).read_text())


def load_all(rel: str) -> list[dict]:
    return [d for d in yaml.safe_load_all((ROOT / rel).read_text()) if d]


@pytest.fixture(scope="module")
def compose() -> dict:
    return load("docker-compose.yml")


def test_compose_has_the_six_services(compose: dict) -> None:
    assert set(compose["services"]) == SERVICES


def test_colloidnav_services_run_the_cli_contract(compose: dict) -> None:
    svc = compose["services"]
    for name in COLLOIDNAV:
        assert svc[name]["command"][0] == name
        assert svc[name]["image"].startswith("${COLLOIDNAV_IMAGE")
        assert svc[name]["build"]["network"] == "host"
        assert set(svc[name]["build"]["args"]) >= {"BASE_IMAGE", "TORCH"}
    assert "tcp://replay:5555" in svc["learner"]["command"]
    assert "--resume" in svc["learner"]["command"]
    assert {"tcp://replay:5555", "tcp://learner:5556"} <= set(svc["actor"]["command"])
    assert "tcp://learner:5556" in svc["evaluator"]["command"]


def test_healthchecks_probe_the_metrics_port(compose: dict) -> None:
    for name in (*COLLOIDNAV, "prometheus", "grafana"):
        test = compose["services"][name]["healthcheck"]["test"]
        assert test[0] in ("CMD", "CMD-SHELL"), name
    for name in COLLOIDNAV:
        probe = " ".join(compose["services"][name]["healthcheck"]["test"])
        assert "urllib" in probe and ":9100/metrics" in probe, name
        assert compose["services"][name]["environment"]["COLLOIDNAV_METRICS_PORT"] == "9100"


def test_start_order_waits_for_health(compose: dict) -> None:
    svc = compose["services"]
    want = {"learner": {"replay"}, "actor": {"replay", "learner"}, "evaluator": {"learner"}}
    for name, deps in want.items():
        assert set(svc[name]["depends_on"]) == deps, name
        for dep in deps:
            assert svc[name]["depends_on"][dep]["condition"] == "service_healthy"


def test_actors_scale_without_host_ports(compose: dict) -> None:
    actor = compose["services"]["actor"]
    assert "ports" not in actor
    assert "container_name" not in actor  # a fixed name would forbid --scale


def test_state_lives_in_named_volumes(compose: dict) -> None:
    svc = compose["services"]
    named = set(compose["volumes"])
    mounts = {
        "learner": "/data/checkpoints",
        "replay": "/data/replay",
        "evaluator": "/data/run",
    }
    for name, target in mounts.items():
        sources = {v.split(":")[0] for v in svc[name]["volumes"] if v.endswith(":" + target)}
        assert sources and sources <= named, name
        assert target in svc[name]["command"]


def test_configuration_and_logs(compose: dict) -> None:
    for name in (*COLLOIDNAV, "prometheus", "grafana"):
        assert compose["services"][name]["restart"].endswith("unless-stopped}"), name
    for name in COLLOIDNAV:
        env = compose["services"][name]["environment"]
        assert env["PYTHONUNBUFFERED"] == "1"
        assert env["COLLOIDNAV_LOG_FORMAT"] == "plain"
        assert env["COLLOIDNAV_SET"] == "${COLLOIDNAV_SET:-}"
    # Host ports come from variables with defaults, on loopback unless the user opens them.
    for name in ("replay", "learner", "prometheus", "grafana"):
        for port in compose["services"][name]["ports"]:
            assert re.fullmatch(r"\$\{PUBLISH_ADDR:-127\.0\.0\.1\}:\$\{\w+:-\d+\}:\d+", port)


def test_monitoring_uses_official_images_and_provisioning(compose: dict) -> None:
    svc = compose["services"]
    assert svc["prometheus"]["image"].startswith("prom/prometheus:")
    assert svc["grafana"]["image"].startswith("grafana/grafana:")
    mounted = {v.split(":")[0] for v in svc["grafana"]["volumes"]}
    assert "./monitoring/grafana/provisioning" in mounted
    assert "./monitoring/grafana/dashboards" in mounted
    for volume in svc["prometheus"]["volumes"] + svc["grafana"]["volumes"]:
        source = volume.split(":")[0]
        if source.startswith("./"):
            assert (ROOT / source).exists(), source
    ds = load("monitoring/grafana/provisioning/datasources/prometheus.yml")["datasources"][0]
    assert ds["url"] == "http://prometheus:9090" and ds["uid"] == "prometheus"


def scrape_jobs(config: dict) -> dict[str, dict]:
    return {job["job_name"]: job for job in config["scrape_configs"]}


@pytest.mark.parametrize(
    ("path", "actor_name"),
    [("monitoring/prometheus.yml", "actor"), ("deploy/swarm/prometheus.yml", "tasks.actor")],
)
def test_prometheus_discovers_actor_replicas_by_dns(path: str, actor_name: str) -> None:
    jobs = scrape_jobs(load(path))
    assert set(jobs) == {"replay", "learner", "evaluator", "actor"}
    (sd,) = jobs["actor"]["dns_sd_configs"]
    assert sd["names"] == [actor_name] and sd["type"] == "A" and sd["port"] == 9100
    for name in ("replay", "learner", "evaluator"):
        assert jobs[name]["static_configs"][0]["targets"] == [f"{name}:9100"]


def test_gpu_override_gives_the_learner_a_gpu_and_cuda_torch() -> None:
    gpu = load("docker-compose.gpu.yml")["services"]
    assert set(gpu) == {"learner"}
    learner = gpu["learner"]
    assert learner["build"]["args"]["TORCH"] == "cuda"
    (device,) = learner["deploy"]["resources"]["reservations"]["devices"]
    assert device["driver"] == "nvidia" and device["capabilities"] == ["gpu"]
    assert learner["environment"]["COLLOIDNAV_DEVICE"].endswith(":-cuda}")
    # A separate tag, so actors keep the small CPU image.
    assert learner["image"] != load("docker-compose.yml")["services"]["learner"]["image"]


def test_smoke_override_keeps_official_images_out_of_the_main_file() -> None:
    smoke = load("scripts/compose.smoke.yml")["services"]
    assert smoke["prometheus"]["build"]["dockerfile"] == "prometheus.Dockerfile"
    assert (ROOT / "monitoring" / "prometheus.Dockerfile").exists()
    assert smoke["grafana"]["profiles"]  # not started by the smoke test


def test_dockerfile_contract() -> None:
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^ARG BASE_IMAGE=python:3\.11-slim$", text, re.M)
    assert re.search(r"^ARG TORCH=cpu$", text, re.M)
    assert 'ENTRYPOINT ["colloidnav"]' in text
    assert re.search(r"^USER (?!root)\w+", text, re.M)
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert {".venv", "runs", ".git"} <= set(ignored)


def test_swarm_stack_runs_the_same_services() -> None:
    stack = load("deploy/swarm/stack.yml")
    svc = stack["services"]
    assert set(svc) == SERVICES
    for name in COLLOIDNAV:
        assert svc[name]["command"] == load("docker-compose.yml")["services"][name]["command"]
        assert "build" not in svc[name]  # stack deploy cannot build
        assert "healthcheck" in svc[name]
    assert "ports" not in svc["actor"]
    assert stack["networks"]["colloidnav"]["driver"] == "overlay"
    for config in stack["configs"].values():
        assert (ROOT / "deploy" / "swarm" / config["file"]).resolve().exists(), config


def test_kubernetes_manifests() -> None:
    kust = load("deploy/k8s/kustomization.yaml")
    docs = [d for rel in kust["resources"] for d in load_all(f"deploy/k8s/{rel}")]
    by_kind: dict[str, dict[str, dict]] = {}
    for d in docs:
        by_kind.setdefault(d["kind"], {})[d["metadata"]["name"]] = d
    deployments, services = by_kind["Deployment"], by_kind["Service"]
    assert set(COLLOIDNAV) <= set(deployments)
    assert {"replay", "learner"} <= set(services)
    ports = {p["port"] for p in services["replay"]["spec"]["ports"]}
    assert 5555 in ports
    assert 5556 in {p["port"] for p in services["learner"]["spec"]["ports"]}
    # Headless: DNS answers with every actor pod, which Prometheus discovers.
    assert services["actor"]["spec"]["clusterIP"] == "None"
    for name in COLLOIDNAV:
        spec = deployments[name]["spec"]
        (container,) = spec["template"]["spec"]["containers"]
        assert container["args"][0] == name
        assert container["envFrom"][0]["configMapRef"]["name"] in by_kind["ConfigMap"]
        assert container["readinessProbe"]["httpGet"]["path"] == "/metrics"
        labels = spec["template"]["metadata"]["labels"]
        assert spec["selector"]["matchLabels"].items() <= labels.items()
    claims = {
        v["persistentVolumeClaim"]["claimName"]
        for d in deployments.values()
        for v in d["spec"]["template"]["spec"].get("volumes", [])
        if "persistentVolumeClaim" in v
    }
    assert claims == set(by_kind["PersistentVolumeClaim"]) == {
        "checkpoints", "replay-snapshots", "run"
    }


PROMQL_WORDS = {"sum", "rate", "irate", "increase", "max", "min", "avg", "count", "by",
                "without", "on", "ignoring", "histogram_quantile", "clamp_min", "topk", "scalar"}


def metric_names(expr: str) -> list[str]:
    """Metric names in a PromQL expression: identifiers outside label lists and ranges."""
    expr = re.sub(r"\b(by|without|on|ignoring)\s*\([^)]*\)", " ", expr)
    expr = re.sub(r"\{[^}]*\}|\[[^\]]*\]", " ", expr)
    return [n for n in re.findall(r"[a-zA-Z_:][a-zA-Z0-9_:]*", expr) if n not in PROMQL_WORDS]


def test_metric_names_of_a_query() -> None:
    expr = 'sum by (actor_id) (rate(colloidnav_a_total{map="x"}[1m])) / max(up)'
    assert metric_names(expr) == ["colloidnav_a_total", "up"]


def dashboard_queries() -> list[str]:
    dash = json.loads(DASHBOARD.read_text())
    return [t["expr"] for p in dash["panels"] for t in p["targets"]]


def test_dashboard_panels_query_colloidnav_metrics() -> None:
    dash = json.loads(DASHBOARD.read_text())
    titles = " ".join(p["title"].lower() for p in dash["panels"])
    for topic in ("steps", "updates", "loss", "success", "lag", "replay size", "insert",
                  "rejected"):
        assert topic in titles, topic
    queries = dashboard_queries()
    assert queries
    for expr in queries:
        metrics = metric_names(expr)
        assert metrics and all(m.startswith("colloidnav_") for m in metrics), (expr, metrics)
    datasource = {p["datasource"]["uid"] for p in dash["panels"]}
    assert datasource == {"prometheus"}


def test_dashboard_json_matches_its_generator() -> None:
    spec = importlib.util.spec_from_file_location("dashboard", ROOT / "monitoring" / "dashboard.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert DASHBOARD.read_text() == module.render(), "run: python monitoring/dashboard.py"
