"""The deployment files a user runs: compose, GPU override, Swarm stack, Kubernetes.

These parse the real files and check what `docker compose up`, `docker stack deploy` and
`kubectl apply -k` rely on; the smoke test (scripts/compose-smoke.sh) runs them for real.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[1]
SERVICES = {"replay", "learner", "actor", "evaluator", "prometheus", "grafana"}
COLLOIDNAV = ("replay", "learner", "actor", "evaluator")
DASHBOARD = ROOT / "monitoring" / "grafana" / "dashboards" / "colloidnav.json"
K8S = ROOT / "deploy" / "k8s"


def load(rel: str) -> dict:
    return yaml.safe_load((ROOT / rel).read_text())


def load_all(rel: str) -> list[dict]:
    return [d for d in yaml.safe_load_all((ROOT / rel).read_text()) if d]


@pytest.fixture(scope="module")
def compose() -> dict:
    return load("docker-compose.yml")


def test_compose_has_the_six_services_the_report_and_the_keys(compose: dict) -> None:
    assert set(compose["services"]) == SERVICES | {"report", "keys"}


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
    # Host ports come from variables with defaults, on loopback unless the user opens them:
    # the ZeroMQ ports through PUBLISH_ADDR, monitoring through its own MONITOR_ADDR.
    addr = {"replay": "PUBLISH_ADDR", "learner": "PUBLISH_ADDR",
            "prometheus": "MONITOR_ADDR", "grafana": "MONITOR_ADDR"}
    for name, var in addr.items():
        for port in compose["services"][name]["ports"]:
            assert re.fullmatch(rf"\$\{{{var}:-127\.0\.0\.1\}}:\$\{{\w+:-\d+\}}:\d+", port), port
    published = {n for n, s in compose["services"].items() if "ports" in s}
    assert published == set(addr)


def test_every_service_has_cpu_and_memory_limits(compose: dict) -> None:
    for name, svc in compose["services"].items():
        limits = svc["deploy"]["resources"]["limits"]
        assert set(limits) == {"cpus", "memory"}, name
        var = name.upper()
        assert re.fullmatch(rf"\$\{{{var}_CPUS:-[0-9.]+\}}", limits["cpus"]), (name, limits)
        assert re.fullmatch(rf"\$\{{{var}_MEMORY:-\d+[mg]\}}", limits["memory"]), (name, limits)
    gpu = load("docker-compose.gpu.yml")["services"]["learner"]["deploy"]["resources"]["limits"]
    assert set(gpu) == {"cpus", "memory"}


def test_grafana_password_has_no_default_and_no_anonymous_access(compose: dict) -> None:
    stack = load("deploy/swarm/stack.yml")
    for env in (compose["services"]["grafana"]["environment"],
                stack["services"]["grafana"]["environment"]):
        # `${VAR:?message}`: compose and stack deploy refuse to run while it is unset.
        assert re.fullmatch(r"\$\{GRAFANA_ADMIN_PASSWORD:\?[^}]+\}",
                            env["GF_SECURITY_ADMIN_PASSWORD"])
        assert env["GF_AUTH_ANONYMOUS_ENABLED"] == "false"
        assert "GF_AUTH_ANONYMOUS_ORG_ROLE" not in env


def compose_variables(*rels: str) -> set[str]:
    text = "\n".join((ROOT / rel).read_text() for rel in rels)
    return set(re.findall(r"(?<!\$)\$\{(\w+)", text))


def test_env_example_lists_every_variable() -> None:
    example = (ROOT / ".env.example").read_text()
    # `VAR=value` lines, most commented out (a default to uncomment); only the password is live.
    listed = dict(re.findall(r"^(?:# )?([A-Z][A-Z0-9_]*)=(.*)$", example, re.M))
    live = re.findall(r"^([A-Z][A-Z0-9_]*)=(.*)$", example, re.M)
    assert live == [("GRAFANA_ADMIN_PASSWORD", "")]
    used = compose_variables("docker-compose.yml", "docker-compose.gpu.yml")
    assert used - set(listed) == set(), "add these to .env.example"
    assert set(listed) - used == set(), "not used by the compose files"
    # The defaults it shows are the compose file's.
    defaults = dict(re.findall(r"\$\{(\w+):-([^}]*)\}",
                               (ROOT / "docker-compose.yml").read_text()))
    for var, default in defaults.items():
        assert listed[var] == default, (var, listed[var], default)
    assert ".env" in (ROOT / ".gitignore").read_text().split()


def test_report_service_reads_the_run_volumes(compose: dict) -> None:
    report = compose["services"]["report"]
    assert report["profiles"] == ["report"]  # `docker compose up` does not start it
    assert report["image"] == compose["services"]["learner"]["image"]
    mounts = {}
    for volume in report["volumes"]:
        source, target, mode = re.fullmatch(r"(\$\{[^}]*\}|[^:]+):([^:]+)(?::(\w+))?",
                                            volume).groups()
        mounts[target] = (source, mode)
    assert mounts["/data/checkpoints"] == ("checkpoints", "ro")
    assert mounts["/data/run"] == ("run", "ro")
    assert mounts["/data/reports"] == ("${REPORT_DIR:-./reports}", None)
    script = report["entrypoint"][-1]
    assert "colloidnav report --run /tmp/run --out /data/reports" in script
    assert "/data/checkpoints /tmp/run/checkpoints" in script
    assert "/data/run/eval.jsonl /tmp/run/eval.jsonl" in script
    assert report["user"].startswith("${REPORT_USER")
    assert "reports" in (ROOT / ".dockerignore").read_text().split()


def test_learner_threads_are_configurable(compose: dict) -> None:
    env = compose["services"]["learner"]["environment"]
    assert env["COLLOIDNAV_TORCH_THREADS"] == "${LEARNER_THREADS:-1}"
    gpu = load("docker-compose.gpu.yml")["services"]["learner"]["environment"]
    assert gpu["COLLOIDNAV_TORCH_THREADS"] == "${LEARNER_THREADS:-4}"
    assert gpu["OMP_NUM_THREADS"] == "${LEARNER_THREADS:-4}"


def test_learner_reads_its_torch_threads_from_the_environment(monkeypatch) -> None:
    import argparse

    from colloidnav.services.learner import main as learner_main

    def parse() -> argparse.Namespace:
        parser = argparse.ArgumentParser()
        learner_main.add_arguments(parser)
        return parser.parse_args([])

    monkeypatch.delenv("COLLOIDNAV_TORCH_THREADS", raising=False)
    assert parse().torch_threads == 1
    monkeypatch.setenv("COLLOIDNAV_TORCH_THREADS", "3")
    assert parse().torch_threads == 3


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
    [("monitoring/prometheus.yml", "actor"), ("deploy/swarm/prometheus.yml", "tasks.actor"),
     ("deploy/k8s/prometheus.yml", "actor.colloidnav.svc.cluster.local")],
)
def test_prometheus_discovers_actor_replicas_by_dns(path: str, actor_name: str) -> None:
    jobs = scrape_jobs(load(path))
    assert set(jobs) == {"replay", "learner", "evaluator", "actor"}
    (sd,) = jobs["actor"]["dns_sd_configs"]
    assert sd["names"] == [actor_name] and sd["type"] == "A" and sd["port"] == 9100
    for name in ("replay", "learner", "evaluator"):
        assert jobs[name]["static_configs"][0]["targets"] == [f"{name}:9100"]
    for job in jobs.values():  # the dashboard's `run` variable reads this label
        assert job["relabel_configs"] == [{"target_label": "run", "replacement": "colloidnav"}]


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


def test_swarm_smoke_uses_the_compose_smoke_settings_and_always_tears_down() -> None:
    """scripts/swarm-smoke.sh: the stack has one environment for all services, so the smoke
    settings travel in COLLOIDNAV_SET; they must be those of scripts/compose.smoke.toml (and
    the replay's minimum size of scripts/compose.smoke.yml). The teardown trap is set before
    the swarm or the stack exists, and removes both."""
    import tomllib

    text = (ROOT / "scripts" / "swarm-smoke.sh").read_text()
    parts = re.findall(r'^SMALL\+?="([^"]*)"', text, re.M)
    assigned = dict(a.split("=", 1) for a in "".join(parts).split(";"))
    toml = tomllib.loads((ROOT / "scripts" / "compose.smoke.toml").read_text())
    want = {f"{section}.{key}": value for section, keys in toml.items()
            for key, value in keys.items()}
    want["replay.min_size"] = int(
        load("scripts/compose.smoke.yml")["services"]["replay"]["environment"]["COLLOIDNAV_MIN_SIZE"])
    assert set(assigned) == set(want)
    for key, value in want.items():
        got = assigned[key]
        if isinstance(value, list):
            assert got.split(",") == value, key
        else:
            assert type(value)(got) == value, key
    text = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))
    trap = text.index("trap cleanup EXIT")
    assert trap < text.index("docker swarm init") and trap < text.index("docker stack deploy")
    remove_stack = text[text.index("remove_stack() {"):text.index("cleanup() {")]
    assert "docker stack rm" in remove_stack and "docker volume rm" in remove_stack
    cleanup = text[text.index("cleanup() {"):trap]
    assert "remove_stack" in cleanup and "docker swarm leave --force" in cleanup
    assert "GRAFANA_REPLICAS=0" in text and "STOP_GRACE_PERIOD=" in text


def test_every_service_gets_its_own_key_files_as_secrets(compose: dict) -> None:
    """Compose and Swarm: each colloidnav service mounts exactly the files of the key set
    that it reads (common.wire.keys.NEEDS) at COLLOIDNAV_KEYS, and binds its metrics for
    Prometheus; the files come from COLLOIDNAV_KEYS_DIR, which the image never holds."""
    from colloidnav.common.wire.keys import NEEDS, key_files

    stack = load("deploy/swarm/stack.yml")
    for spec, where, keys_dir in ((compose, "compose", "./keys"), (stack, "swarm", "../../keys")):
        files = {Path(f).name for f in key_files(Path("."))}
        assert set(spec["secrets"]) == files, where
        for name, secret in spec["secrets"].items():
            assert secret["file"] == f"${{COLLOIDNAV_KEYS_DIR:-{keys_dir}}}/{name}", where
        for role in COLLOIDNAV:
            svc = spec["services"][role]
            env = svc["environment"]
            assert env["COLLOIDNAV_KEYS"] == "/run/secrets", (where, role)
            assert env["COLLOIDNAV_METRICS_ADDR"] == "0.0.0.0", (where, role)
            names = [m if isinstance(m, str) else m["source"] for m in svc["secrets"]]
            assert sorted(names) == sorted(NEEDS[role]), (where, role)
            if where == "swarm":  # the image's user reads them, nobody else
                for m in svc["secrets"]:
                    assert (m["uid"], m["gid"], m["mode"]) == ("1000", "1000", 0o400), role
        for name in ("prometheus", "grafana"):
            assert "secrets" not in spec["services"][name], (where, name)
    keys = compose["services"]["keys"]
    assert keys["profiles"] == ["keys"]  # `docker compose up` does not start it
    assert keys["entrypoint"][:4] == ["colloidnav", "keys", "--out", "/keys"]
    assert keys["entrypoint"][-2:] == ["--owner", "1000:1000"]  # the image's user
    assert keys["volumes"] == ["${COLLOIDNAV_KEYS_DIR:-./keys}:/keys"]
    assert "keys" in (ROOT / ".dockerignore").read_text().split()
    assert "keys/" in (ROOT / ".gitignore").read_text().split()


def test_swarm_stack_runs_the_same_services() -> None:
    stack = load("deploy/swarm/stack.yml")
    svc = stack["services"]
    assert set(svc) == SERVICES
    # The last checkpoint and replay snapshot are written on SIGTERM: more than Docker's 10 s.
    for name in ("replay", "learner"):
        assert re.fullmatch(r"\$\{STOP_GRACE_PERIOD:-\d+s\}", svc[name]["stop_grace_period"])
    for name in COLLOIDNAV:
        assert svc[name]["command"] == load("docker-compose.yml")["services"][name]["command"]
        assert "build" not in svc[name]  # stack deploy cannot build
        assert "healthcheck" in svc[name]
    assert "ports" not in svc["actor"]
    assert stack["networks"]["colloidnav"]["driver"] == "overlay"
    for config in stack["configs"].values():
        assert (ROOT / "deploy" / "swarm" / config["file"]).resolve().exists(), config


def k8s_sources() -> list[dict]:
    """deploy/k8s as `kubectl kustomize` renders it, read without kubectl: the resources, and
    one ConfigMap per configMapGenerator entry (under its unhashed name)."""
    kust = load("deploy/k8s/kustomization.yaml")
    docs = [d for rel in kust["resources"] for d in load_all(f"deploy/k8s/{rel}")]
    for gen in kust["configMapGenerator"]:
        data = {Path(f).name: (K8S / f).read_text() for f in gen.get("files", [])}
        for env_file in gen.get("envs", []):
            for line in (K8S / env_file).read_text().splitlines():
                if line.strip() and not line.startswith("#"):
                    key, _, value = line.partition("=")
                    data[key] = value
        docs.append({"apiVersion": "v1", "kind": "ConfigMap", "data": data,
                     "metadata": {"name": gen["name"], "namespace": kust["namespace"]}})
    return docs


def by_kind(docs: list[dict]) -> dict[str, dict[str, dict]]:
    kinds: dict[str, dict[str, dict]] = {}
    for d in docs:
        kinds.setdefault(d["kind"], {})[d["metadata"]["name"]] = d
    return kinds


@pytest.fixture(scope="module")
def k8s() -> dict[str, dict[str, dict]]:
    return by_kind(k8s_sources())


def pod_specs(k8s: dict) -> dict[str, dict]:
    return {name: d["spec"]["template"]["spec"] for name, d in k8s["Deployment"].items()}


def config_map_refs(pod: dict) -> set[str]:
    refs = {v["configMap"]["name"] for v in pod.get("volumes", []) if "configMap" in v}
    for c in pod["containers"]:
        refs |= {e["configMapRef"]["name"] for e in c.get("envFrom", []) if "configMapRef" in e}
    return refs


def test_kubernetes_manifests(k8s: dict) -> None:
    deployments, services = k8s["Deployment"], k8s["Service"]
    assert set(deployments) == set(COLLOIDNAV) | {"prometheus", "grafana"}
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
        assert container["envFrom"][0]["configMapRef"]["name"] == "colloidnav-env"
        assert container["readinessProbe"]["httpGet"]["path"] == "/metrics"
    for name, d in deployments.items():
        spec = d["spec"]
        labels = spec["template"]["metadata"]["labels"]
        assert spec["selector"]["matchLabels"].items() <= labels.items(), name
        assert config_map_refs(spec["template"]["spec"]) <= set(k8s["ConfigMap"]), name
        assert name in services, name
    claims = {
        v["persistentVolumeClaim"]["claimName"]
        for d in deployments.values()
        for v in d["spec"]["template"]["spec"].get("volumes", [])
        if "persistentVolumeClaim" in v
    }
    assert claims == set(k8s["PersistentVolumeClaim"]) == {
        "checkpoints", "replay-snapshots", "run", "prometheus-data"
    }
    # The final checkpoint and snapshot are written on SIGTERM.
    for name in ("replay", "learner"):
        assert deployments[name]["spec"]["template"]["spec"]["terminationGracePeriodSeconds"] >= 60
    learner_env = {e["name"]: e["value"] for e in
                   deployments["learner"]["spec"]["template"]["spec"]["containers"][0]["env"]}
    assert learner_env["COLLOIDNAV_TORCH_THREADS"] == "1"


def test_kubernetes_config_maps_come_from_generators(k8s: dict) -> None:
    kust = load("deploy/k8s/kustomization.yaml")
    written = [d for rel in kust["resources"] for d in load_all(f"deploy/k8s/{rel}")]
    assert not [d for d in written if d["kind"] == "ConfigMap"], "use configMapGenerator"
    assert set(k8s["ConfigMap"]) == {"colloidnav-env", "prometheus-config", "grafana-datasources",
                                     "grafana-dashboard-provider", "grafana-dashboards"}
    env = k8s["ConfigMap"]["colloidnav-env"]["data"]
    assert env["COLLOIDNAV_METRICS_PORT"] == "9100" and env["COLLOIDNAV_LOG_FORMAT"] == "plain"
    assert env["OMP_NUM_THREADS"] == "1" and env["COLLOIDNAV_SET"] == ""
    # Kustomize reads no file outside deploy/k8s, so the dashboard is a copy: the same one.
    copy = K8S / "grafana" / "colloidnav.json"
    fix = f"run: cp {DASHBOARD.relative_to(ROOT)} {copy.relative_to(ROOT)}"
    assert copy.read_text() == DASHBOARD.read_text(), fix
    ds = yaml.safe_load(k8s["ConfigMap"]["grafana-datasources"]["data"]["datasources.yml"])
    assert ds["datasources"][0]["url"] == "http://prometheus:9090"
    assert ds["datasources"][0]["uid"] == "prometheus"


def test_kubernetes_pods_mount_only_their_own_key_files(k8s: dict) -> None:
    from colloidnav.common.wire.keys import NEEDS

    env = k8s["ConfigMap"]["colloidnav-env"]["data"]
    assert env["COLLOIDNAV_KEYS"] == "/etc/colloidnav/keys"
    assert env["COLLOIDNAV_METRICS_ADDR"] == "0.0.0.0"
    pods = pod_specs(k8s)
    for role in COLLOIDNAV:
        volumes = {v["name"]: v for v in pods[role]["volumes"]}
        (container,) = pods[role]["containers"]
        keys_dir = env["COLLOIDNAV_KEYS"]
        (mount,) = [m for m in container["volumeMounts"] if m["mountPath"] == keys_dir]
        secret = volumes[mount["name"]]["secret"]
        assert secret["secretName"] == "colloidnav-keys" and not secret.get("optional"), role
        assert sorted(i["key"] for i in secret["items"]) == sorted(NEEDS[role]), role
        assert all(i["key"] == i["path"] for i in secret["items"]), role
        assert secret["defaultMode"] == 0o440 and mount["readOnly"] is True, role
        assert pods[role]["securityContext"]["fsGroup"] == 1000, role  # the group reads them
    for name in ("prometheus", "grafana"):
        mounts = [m["mountPath"] for m in pods[name]["containers"][0].get("volumeMounts", [])]
        assert env["COLLOIDNAV_KEYS"] not in mounts, name


def test_kubernetes_limits_and_security_context(k8s: dict) -> None:
    for name, pod in pod_specs(k8s).items():
        ctx = pod["securityContext"]
        assert ctx["runAsNonRoot"] is True and ctx["runAsUser"] > 0, name
        assert ctx["seccompProfile"]["type"] == "RuntimeDefault", name
        assert not pod.get("hostNetwork") and not pod.get("hostPID"), name
        for c in pod["containers"] + pod.get("initContainers", []):
            for kind in ("requests", "limits"):
                assert {"cpu", "memory"} <= set(c["resources"][kind]), (name, kind)
            sc = c["securityContext"]
            assert sc["allowPrivilegeEscalation"] is False, name
            assert sc["capabilities"]["drop"] == ["ALL"], name
            assert not sc.get("privileged") and sc.get("runAsUser", 1) != 0, name


def test_kubernetes_monitoring(k8s: dict) -> None:
    pods = pod_specs(k8s)
    volumes = {v["name"]: v for v in pods["prometheus"]["volumes"]}
    (prometheus,) = pods["prometheus"]["containers"]
    mounts = {m["mountPath"]: m["name"] for m in prometheus["volumeMounts"]}
    assert volumes[mounts["/prometheus"]]["persistentVolumeClaim"]["claimName"] == "prometheus-data"
    assert k8s["Deployment"]["prometheus"]["spec"]["strategy"]["type"] == "Recreate"  # RWO
    (grafana,) = pods["grafana"]["containers"]
    assert grafana["image"].startswith("grafana/grafana:")
    env = {e["name"]: e for e in grafana["env"]}
    secret = env["GF_SECURITY_ADMIN_PASSWORD"]["valueFrom"]["secretKeyRef"]
    assert secret["name"] == "grafana-admin" and not secret.get("optional")
    assert "Secret" not in k8s  # neither the password nor keys ship with a default
    assert env["GF_AUTH_ANONYMOUS_ENABLED"]["value"] == "false"
    volumes = {v["name"]: v for v in pods["grafana"]["volumes"]}
    mounted = {m["mountPath"]: volumes[m["name"]] for m in grafana["volumeMounts"]}
    assert mounted["/etc/grafana/provisioning/datasources"]["configMap"]["name"] == (
        "grafana-datasources")
    assert mounted["/var/lib/grafana/dashboards"]["configMap"]["name"] == "grafana-dashboards"
    provider = yaml.safe_load(
        k8s["ConfigMap"]["grafana-dashboard-provider"]["data"]["dashboards.yml"])
    assert provider["providers"][0]["options"]["path"] == "/var/lib/grafana/dashboards"


def label_selects(selector: dict, labels: dict[str, str]) -> bool:
    assert set(selector) <= {"matchLabels", "matchExpressions"}, selector
    if not selector.get("matchLabels", {}).items() <= labels.items():
        return False
    for e in selector.get("matchExpressions", []):
        value, op = labels.get(e["key"]), e["operator"]
        ok = {"In": value in e.get("values", []), "NotIn": value not in e.get("values", []),
              "Exists": e["key"] in labels, "DoesNotExist": e["key"] not in labels}[op]
        if not ok:
            return False
    return True


def ingress_allowed(policies: list[dict], dst: dict, src: dict, port: int) -> bool:
    """NetworkPolicy semantics for two pods of one namespace: may `src` reach `dst`:port?"""
    applying = [p["spec"] for p in policies if label_selects(p["spec"]["podSelector"], dst)
                and "Ingress" in p["spec"].get("policyTypes", ["Ingress"])]
    if not applying:
        return True
    for spec in applying:
        for rule in spec.get("ingress", []):
            peers = rule.get("from")
            peer_ok = peers is None or any(
                set(peer) == {"podSelector"} and label_selects(peer["podSelector"], src)
                for peer in peers)
            ports = rule.get("ports")
            if peer_ok and (ports is None or any(p.get("port") == port for p in ports)):
                return True
    return False


def test_kubernetes_network_policy_admits_only_the_services_own_pods(k8s: dict) -> None:
    policies = list(k8s["NetworkPolicy"].values())
    pods = {name: d["spec"]["template"]["metadata"]["labels"]
            for name, d in k8s["Deployment"].items()}
    # Another application's pod in the same namespace, and one that claims a component
    # label without being colloidnav's.
    strangers = [{"app": "other"}, {"app.kubernetes.io/component": "actor"}]

    def sources(dst: str, port: int) -> set[str]:
        allowed = {s for s, labels in pods.items() if s != dst
                   and ingress_allowed(policies, pods[dst], labels, port)}
        for labels in strangers:
            if ingress_allowed(policies, pods[dst], labels, port):
                allowed.add(f"stranger {labels}")
        return allowed

    assert sources("replay", 5555) == {"actor", "learner"}
    assert sources("learner", 5556) == {"actor", "evaluator"}
    for name in COLLOIDNAV:
        assert sources(name, 9100) == {"prometheus"}, name
    assert sources("prometheus", 9090) == {"grafana"}
    assert len(sources("grafana", 3000)) == len(pods) - 1 + len(strangers)  # its UI is open
    for name in ("replay", "learner", "actor", "evaluator", "prometheus"):
        for port in (22, 5555, 5556, 9090, 9100, 3000):
            assert not any(s.startswith("stranger") for s in sources(name, port)), (name, port)


def kubectl_kustomize() -> list[dict]:
    kubectl = shutil.which("kubectl")
    if kubectl is None:
        pytest.skip("kubectl is not installed: the kustomize rendering is not checked")
    env = {**os.environ, "KUBECONFIG": os.devnull}  # rendering needs no cluster
    out = subprocess.run([kubectl, "kustomize", str(K8S)], capture_output=True, text=True,
                         timeout=120, env=env, check=False)
    assert out.returncode == 0, out.stderr
    return [d for d in yaml.safe_load_all(out.stdout) if d]


def test_kustomize_renders_and_validates_offline(k8s: dict) -> None:
    """`kubectl kustomize deploy/k8s`, each object checked against the Kubernetes API's schemas
    (strict: unknown fields fail too) with the schemas that kubernetes-validate ships."""
    kv = pytest.importorskip("kubernetes_validate")
    rendered = kubectl_kustomize()
    kinds = by_kind(rendered)
    assert {k: set(v) for k, v in kinds.items() if k != "ConfigMap"} == {
        k: set(v) for k, v in k8s.items() if k != "ConfigMap"}
    for d in rendered:
        if d["kind"] != "Namespace":
            assert d["metadata"]["namespace"] == "colloidnav", d["metadata"]["name"]
        for version in ("1.29.0", kv.utils.latest_version()):
            kv.validate(d, version, strict=True)
    # Generated ConfigMaps carry a content hash, and every reference names the hashed one.
    generated = set(kinds["ConfigMap"])
    for name in k8s["ConfigMap"]:
        assert len([g for g in generated if re.fullmatch(rf"{name}-[a-z0-9]{{10}}", g)]) == 1
    for name, d in kinds["Deployment"].items():
        assert config_map_refs(d["spec"]["template"]["spec"]) <= generated, name
    assert {d["spec"]["template"]["spec"]["containers"][0]["image"]
            for n, d in kinds["Deployment"].items() if n in COLLOIDNAV} == {"colloidnav:latest"}


# --- Build: the CPU torch wheel, a bare clone, no package host named -----------------------

def make_dry_run(*args: str) -> str:
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    out = subprocess.run(["make", "-n", "-B", "venv", "VENV=/nonexistent/venv", *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=60, check=True)
    return out.stdout.replace("\\\n", " ")


def test_makefile_installs_the_cpu_torch_build_with_a_fallback() -> None:
    pin = re.search(r'"torch==([^"]+)"', (ROOT / "pyproject.toml").read_text()).group(1)
    lines = [" ".join(line.split()) for line in make_dry_run().splitlines()]
    (torch_line,) = [line for line in lines if f"install -q torch=={pin}" in line]
    first, fallback = torch_line.split(" || ")
    assert first.endswith("--extra-index-url https://download.pytorch.org/whl/cpu")
    assert fallback == f"/nonexistent/venv/bin/python -m pip install -q torch=={pin}"
    assert "--index-url" not in first.replace("--extra-index-url", "")  # never replaces pip's
    # The torch step comes before the project's own install, which would otherwise pull torch.
    project = next(i for i, line in enumerate(lines) if "-e '.[dev]'" in line)
    assert lines.index(torch_line) < project
    assert "--extra-index-url" not in make_dry_run("TORCH_INDEX=")


def test_makefile_falls_back_to_the_configured_indexes(tmp_path: Path) -> None:
    """A python whose pip fails whenever the CPU index is named: `make venv` still finishes."""
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    venv = tmp_path / "venv"
    (venv / "bin").mkdir(parents=True)
    log = tmp_path / "pip.log"
    fake = venv / "bin" / "python"
    fake.write_text(f'#!/bin/sh\necho "$*" >> {log}\n'
                    'case "$*" in *--extra-index-url*) exit 1;; esac\n')
    fake.chmod(0o755)
    subprocess.run(["make", "-B", "venv", f"VENV={venv}"], cwd=ROOT, capture_output=True,
                   text=True, timeout=60, check=True)
    calls = log.read_text().splitlines()
    torch = [c for c in calls if "torch==" in c]
    assert len(torch) == 2 and "--extra-index-url" in torch[0]
    assert "--extra-index-url" not in torch[1]
    assert (venv / ".installed").exists()


def tracked_text_files() -> dict[str, str]:
    try:
        names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                               text=True, timeout=60, check=True).stdout.split("\0")
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    texts = {}
    for name in filter(None, names):
        path = ROOT / name
        if path.is_file() and path.stat().st_size < 2_000_000:
            try:
                texts[name] = path.read_text()
            except UnicodeDecodeError:
                continue
    return texts


# Words that name package archives, indexes and their mirrors, as parts of a host name.
MIRROR_WORDS = ("pypi", "pythonhosted", "debian", "ubuntu", "npmjs", "yarnpkg", "mirror",
                "mirrors", "tuna", "aliyun", "ustc", "douban", "artifactory", "nexus", "devpi")
HOST = re.compile(r"\b(?:[a-z0-9-]+\.)+(?:org|com|net|io|cn|edu|dev|de|uk|jp)\b", re.I)
INFRA = ("Makefile", "Dockerfile", "docker-compose", ".env.example", "pyproject.toml",
         "scripts/", "deploy/", ".ci/", "monitoring/")
# Hosts the deployment files may name: PyTorch's own wheel index, and the services' names.
INFRA_URL_HOSTS = {"download.pytorch.org", "127.0.0.1", "localhost", "0.0.0.0", "prometheus",
                   "grafana", "replay", "learner", "HOST", "MANAGER"}


def test_no_package_mirror_host_is_named() -> None:
    for name, text in tracked_text_files().items():
        for host in HOST.findall(text):
            parts = re.split(r"[.-]", host.lower())
            assert not set(parts) & set(MIRROR_WORDS), f"{name} names the host {host}"
        if name.startswith(INFRA):
            for host in re.findall(r"\b[a-z][a-z0-9+.-]*://([A-Za-z0-9_.-]+)", text):
                assert host in INFRA_URL_HOSTS, f"{name} names the host {host}"


def shell_function(script: str, name: str) -> str:
    text = (ROOT / script).read_text()
    match = re.search(rf"^{name}\(\) \{{\n.*?^\}}\n", text, re.M | re.S)
    assert match, f"{script} has no function {name}"
    return match.group(0)


def test_docker_setup_needs_no_venv(tmp_path: Path) -> None:
    """From a folder with no .venv, the wheel step takes any python3 that has pip."""
    if shutil.which("python3") is None or shutil.which("bash") is None:
        pytest.skip("needs bash and python3")
    func = shell_function("scripts/docker-setup.sh", "find_pip_python")
    run = subprocess.run(["bash", "-c", f"{func}\nfind_pip_python"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60, env={**os.environ, "PY": ""})
    has_pip = subprocess.run(["python3", "-m", "pip", "--version"], capture_output=True,
                             timeout=60).returncode == 0
    assert (run.stdout.strip(), run.returncode) == (("python3", 0) if has_pip else ("", 1))
    assert ".venv/bin" not in (ROOT / "scripts" / "compose-smoke.sh").read_text()
