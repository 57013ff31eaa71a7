"""The deployment files a user runs: compose (+ GPU and smoke overrides), Swarm, Kubernetes.

Each file set is read as its tool reads it (`docker compose config`, `docker stack config`,
or tests/compose_schema.py's fallback where the Docker CLI is missing; deploy/k8s as
kustomize assembles it) into one model per platform (compose_schema.platform). The tests
check what connects to what: every command line parses with the real `colloidnav` CLI, every
client dials the port its server binds, Prometheus scrapes every replica where it serves
metrics, each service holds the key files it reads. scripts/compose-smoke.sh runs it for real.
"""

from __future__ import annotations

import functools
import os
import re
import shutil
import subprocess
from pathlib import Path

import compose_schema as deploy
import pytest
import yaml
from compose_schema import ROOT, ComposeError, connections, parsed, platform

PLATFORMS = [*deploy.FILES, "kubernetes"]
COMPOSE = [p for p in deploy.FILES if p.startswith("compose")]
STATE = {"replay": "snapshot_dir", "learner": "checkpoint_dir", "evaluator": "run_dir"}
NO_DOCKER = "the docker CLI with its compose plugin is not installed (the schema check runs)"
VALIDATORS = [pytest.param("docker", marks=pytest.mark.skipif(not deploy.DOCKER,
                                                              reason=NO_DOCKER)), "schema"]


# --- validation ----------------------------------------------------------------------------

@pytest.mark.parametrize("validator", VALIDATORS)
@pytest.mark.parametrize("name", deploy.FILES)
def test_files_pass_compose_validation(name: str, validator: str) -> None:
    """A file `docker compose up` or `docker stack deploy` refuses: nothing starts."""
    assert deploy.render(name, validator)["services"]


def _set(path: str, value: object):
    *parents, last = path.split(".")
    return lambda d: functools.reduce(lambda node, k: node[k], parents, d).update({last: value})


MUTATIONS = {
    "misspelt key": lambda d: d["services"]["learner"].update(
        depend_on=d["services"]["learner"].pop("depends_on")),
    "undefined dependency": _set("services.evaluator.depends_on", {"lerner": {}}),
    "undeclared volume": lambda d: d["volumes"].pop("checkpoints"),
    "undeclared secret": lambda d: d["secrets"].pop("actor.key"),
    "no image": lambda d: d["services"]["prometheus"].pop("image"),
    "bad port": _set("services.replay.ports", ["abc:5555"]),
    "bad condition": _set("services.learner.depends_on.replay.condition", "service_healty"),
    "bad replicas": _set("services.actor.deploy.replicas", "two"),
}


@pytest.mark.parametrize("validator", VALIDATORS)
@pytest.mark.parametrize("mutation", MUTATIONS)
def test_validation_rejects_a_broken_compose_file(tmp_path: Path, mutation: str,
                                                  validator: str) -> None:
    """A validator (the schema fallback above all) that passes broken files hides faults."""
    cfg = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    MUTATIONS[mutation](cfg)
    (tmp_path / "docker-compose.yml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(ComposeError):
        deploy.VALIDATORS[validator]([tmp_path / "docker-compose.yml"], deploy.ENV, ROOT)


@pytest.mark.skipif(not deploy.DOCKER, reason=NO_DOCKER)
@pytest.mark.parametrize("name", deploy.FILES)
def test_schema_fallback_reads_the_files_as_docker_does(name: str) -> None:
    """Without docker, a fallback that reads the files otherwise checks another stack."""
    real, fallback = (deploy.compose_platform(deploy.render(name, v), name == "swarm")
                      for v in ("docker", "schema"))
    assert fallback.services == real.services and fallback.secret_files == real.secret_files


def test_grafana_will_not_start_without_an_admin_password() -> None:
    """Grafana with a default or empty admin password, or anonymous access, is open to all."""
    example = dict(re.findall(r"^([A-Z]\w*)=(.*)$", (ROOT / ".env.example").read_text(), re.M))
    for name in deploy.FILES:
        for env in ({}, example):  # unset, and `cp .env.example .env` left unedited
            with pytest.raises(ComposeError, match="GRAFANA_ADMIN_PASSWORD"):
                deploy.render_exactly(name, env)
    k8s = deploy.by_kind(deploy.k8s_sources())
    assert "Secret" not in k8s  # neither the password nor the keys ship with a default
    (grafana,) = k8s["Deployment"]["grafana"]["spec"]["template"]["spec"]["containers"]
    ref = {e["name"]: e for e in grafana["env"]}["GF_SECURITY_ADMIN_PASSWORD"]
    assert not ref["valueFrom"]["secretKeyRef"].get("optional")
    for name in PLATFORMS:
        env = platform(name).services["grafana"].env
        assert env.get("GF_AUTH_ANONYMOUS_ENABLED", "false") == "false", name


# --- what connects to what, on every platform -----------------------------------------------

@pytest.mark.parametrize("name", PLATFORMS)
def test_every_service_starts_with_the_command_line_it_is_given(name: str, tmp_path) -> None:
    """A flag or variable the CLI rejects, a config file not mounted: the container exits."""
    from colloidnav.common.config import load_config
    from colloidnav.common.wire.keys import check_bind, check_metrics_bind

    services = platform(name).services
    assert sorted(s.role for s in services.values() if s.role) == sorted(deploy.ROLES)
    for svc_name, svc in services.items():
        if svc.argv is None:
            continue
        a = deploy.parse(svc)
        if getattr(a, "bind", None):
            check_bind(a.bind, keys=a.keys is not None, insecure=a.insecure, what=svc_name)
        if getattr(a, "metrics_addr", None):
            check_metrics_bind(a)
        if getattr(a, "config", None):
            assert svc.files.get(str(a.config)), f"{svc_name}: {a.config} is not mounted"
            (tmp_path / "config.toml").write_text(svc.files[str(a.config)])
            with deploy.container_env(svc):
                load_config(tmp_path / "config.toml", a.set)


@pytest.mark.parametrize("name", PLATFORMS)
def test_clients_dial_the_port_their_server_binds(name: str) -> None:
    """A client dialling a port nobody binds, or a server bound to loopback, waits forever."""
    from colloidnav.common.wire.keys import is_loopback

    args = parsed(name)
    for client, server, port in connections(name):  # ZeroMQ links go to the server's --bind
        want = ({deploy.endpoint(args[server].bind)[1]} if client in args
                else deploy.listening(name, server))
        assert port in want, (client, server, port)
    for a in args.values():
        assert not getattr(a, "bind", None) or not is_loopback(deploy.endpoint(a.bind)[0])
    for svc_name, port in platform(name).entry_ports:  # published ports, Kubernetes Services
        assert port in deploy.listening(name, svc_name), (svc_name, port)


@pytest.mark.parametrize("name", PLATFORMS)
def test_prometheus_scrapes_every_replica_at_its_metrics_port(name: str) -> None:
    """A wrong target or port, or replicas not discovered: the dashboard goes blank."""
    from colloidnav.common.wire.keys import is_loopback

    services, jobs = platform(name).services, deploy.scrape_config(name)["scrape_configs"]
    scraped = {(s, port) for c, s, port in connections(name) if c == "prometheus"}
    discovered = {platform(name).discover(n) for job in jobs
                  for sd in job.get("dns_sd_configs", []) for n in sd["names"]}
    assert {s for s, _ in scraped} == set(parsed(name)), "every service is scraped"
    for svc_name, port in scraped:
        assert port == parsed(name)[svc_name].metrics_port, svc_name
    for svc_name, a in parsed(name).items():
        assert not is_loopback(a.metrics_addr), svc_name  # Prometheus is another container
        assert services[svc_name].probes == {a.metrics_port}, svc_name  # healthy = serving
        assert services[svc_name].replicas == 1 or svc_name in discovered, svc_name
    for job in jobs:  # the label the dashboard's `run` variable reads
        assert "run" in {r.get("target_label") for r in job.get("relabel_configs", [])}


@pytest.mark.parametrize("name", PLATFORMS)
def test_grafana_shows_the_dashboard_from_this_prometheus(name: str) -> None:
    """A datasource pointing elsewhere, a uid the panels lack, a stale copy: no graphs."""
    assert ("grafana", "prometheus", deploy.MONITORING_PORTS["prometheus"]) in connections(name)
    grafana = platform(name).services["grafana"]
    uids = {d["uid"] for d in deploy.grafana_files(name, "datasources/", "datasources")}
    folders = {pr["options"]["path"]
               for pr in deploy.grafana_files(name, "dashboards/", "providers")}
    dashboards = [text for path, text in grafana.files.items()
                  if path.endswith(".json") and str(Path(path).parent) in folders]
    source = ROOT / "monitoring" / "grafana" / "dashboards" / "colloidnav.json"
    assert dashboards == [source.read_text()], "deploy/k8s: cp the monitoring dashboard"
    used = set(re.findall(r'"datasource":\s*\{[^}]*"uid":\s*"([^"$]+)"', dashboards[0]))
    assert used <= uids, used - uids
    home = grafana.env.get("GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH")
    assert home is None or home in grafana.files


@pytest.mark.parametrize("name", PLATFORMS)
def test_each_service_holds_exactly_the_key_files_it_reads(name: str) -> None:
    """A key file missing stops the service; one too many hands it another party's key."""
    from colloidnav.common.wire.keys import NEEDS, key_files

    names = {f.name for f in key_files(Path("."))}
    for svc_name, svc in platform(name).services.items():
        if svc.role:
            keys = parsed(name)[svc_name].keys
            assert {Path(f).name for f in svc.files if Path(f).parent == keys} == set(
                NEEDS[svc.role]), svc_name
        elif svc_name != "keys":
            assert not {Path(f).name for f in svc.files} & names, svc_name


@pytest.mark.parametrize("name", PLATFORMS)
def test_training_state_survives_a_restart(name: str) -> None:
    """Checkpoints, snapshots or the eval log off the volumes, or no --resume: all is lost."""
    services = platform(name).services
    for svc_name, a in parsed(name).items():
        svc = services[svc_name]
        if svc.role == "learner":
            assert a.resume, svc_name
        if svc.role in STATE:
            path = Path(getattr(a, STATE[svc.role]))
            kept = [Path(t) for t, (kind, _) in svc.mounts.items() if kind in ("volume", "claim")]
            assert any(t == path or t in path.parents for t in kept), (svc_name, path)
        if svc.role in ("replay", "learner"):  # they write the last one on SIGTERM
            assert svc.stop_grace_s >= 30, svc_name


@pytest.mark.parametrize("name", PLATFORMS)
def test_every_image_and_mounted_file_exists(name: str) -> None:
    """A missing Dockerfile, config or provisioning file: the build fails or a mount is empty;
    an image pulled by tag alone may change under it."""
    for svc_name, svc in platform(name).services.items():
        assert not svc.missing, (svc_name, svc.missing)
        if svc.build:
            assert (Path(svc.build["context"]) / svc.build["dockerfile"]).is_file(), svc_name
        elif svc.image not in deploy.built_images():  # a registry's: by tag and digest
            assert re.fullmatch(deploy.PINNED, svc.image), (svc_name, svc.image)


# --- compose ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", COMPOSE)
def test_services_waited_for_have_a_healthcheck(name: str) -> None:
    """`condition: service_healthy` on a service without a healthcheck fails `up`."""
    services = platform(name).services
    for svc_name, svc in services.items():
        for dep in svc.waits_for:
            assert services[dep].healthcheck, f"{svc_name} waits for {dep}"


def test_actor_replicas_are_configurable_and_scale() -> None:
    """ACTORS ignored, or a fixed host port or container name on the actor: no scaling."""
    for name in ("compose", "swarm"):
        assert platform(name, ACTORS="5").services["actor"].replicas == 5, name
        actor = platform(name).services["actor"]
        assert not actor.fixed_name and all(hp is None for _, hp, _ in actor.published), name


def test_ports_are_published_on_loopback_unless_opened() -> None:
    """A port open to the network by default, or PUBLISH_ADDR opening monitoring too."""
    def open_to_all(**env: str) -> set[str]:
        return {n for n, s in platform("compose", **env).services.items()
                for host, _, _ in s.published if host != "127.0.0.1"}

    servers = {n for n, a in parsed("compose").items() if getattr(a, "bind", None)}
    published = {n for n, s in platform("compose").services.items() if s.published}
    assert open_to_all() == set()
    assert open_to_all(PUBLISH_ADDR="0.0.0.0") == servers
    assert open_to_all(MONITOR_ADDR="0.0.0.0") == published - servers


@pytest.mark.parametrize("name", PLATFORMS)
def test_every_service_has_cpu_and_memory_limits(name: str) -> None:
    """A service without limits can starve the others on the host; a reservation (request)
    above its limit: the task or pod never starts."""
    for svc_name, svc in platform(name).services.items():
        assert {"cpu", "memory"} <= set(svc.limits), svc_name
        for key, reserved in svc.reserved.items():
            assert reserved <= svc.limits[key], (svc_name, key)


def test_swarm_sizes_services_as_compose_limits_and_reserves_only_when_asked() -> None:
    """Swarm's limits drifting from compose's (or their variables), or a default reservation
    that leaves the tasks of a one-node swarm on a small machine pending."""
    swarm, compose = (platform(n).services for n in ("swarm", "compose"))
    for svc_name, svc in swarm.items():
        assert svc.limits == compose[svc_name].limits, svc_name
        assert not any(svc.reserved.values()), svc_name
    for svc_name in swarm:  # the same knobs as compose: REPLAY_CPUS, REPLAY_MEMORY, ...
        var = svc_name.upper()
        env = {f"{var}_CPUS": "0.75", f"{var}_MEMORY": "3g", f"{var}_RESERVED_CPUS": "0.5",
               f"{var}_RESERVED_MEMORY": "1g"}
        sized = platform("swarm", **env).services[svc_name]
        assert sized.limits == {"cpu": 0.75, "memory": 3 * 2**30}, svc_name
        assert sized.reserved == {"cpu": 0.5, "memory": 2**30}, svc_name
        assert platform("compose", **env).services[svc_name].limits == sized.limits, svc_name


def test_env_example_lists_every_variable_with_its_real_default() -> None:
    """A setting missing from .env.example, or a default shown there that is not the real one."""
    listed = dict(re.findall(r"^(?:# )?([A-Z][A-Z0-9_]*)=(.*)$",
                             (ROOT / ".env.example").read_text(), re.M))
    used = {f: set(re.findall(r"(?<!\$)\$\{(\w+)", (ROOT / f).read_text()))
            for f in deploy.FILES["compose+gpu"]}
    assert set().union(*used.values()) == set(listed)
    defaults = {k: v for k, v in listed.items() if k != "GRAFANA_ADMIN_PASSWORD"}
    assert deploy.render("compose", **defaults) == deploy.render("compose")
    gpu_only = {k: defaults[k] for k in used["docker-compose.gpu.yml"] - used["docker-compose.yml"]}
    assert deploy.render("compose+gpu", **gpu_only) == deploy.render("compose+gpu")


def test_gpu_override_gives_only_the_learner_a_gpu() -> None:
    """The CUDA build overwriting the actors' CPU image, or the learner left on the CPU."""
    gpu, cpu = platform("compose+gpu").services, platform("compose").services
    assert {n for n in gpu if gpu[n] != cpu[n]} == {"learner"}
    learner = gpu["learner"]
    assert learner.gpu and learner.build["args"]["TORCH"] == "cuda"
    assert learner.image not in {s.image for n, s in gpu.items() if n != "learner"}
    assert parsed("compose+gpu")["learner"].device == "cuda"


def test_report_and_keys_services_use_the_stacks_volumes_and_key_folder() -> None:
    """`run --rm report` reading empty volumes, or `run --rm keys` writing where none read."""
    svc, a = platform("compose").services, parsed("compose")
    report = {src for _, src in svc["report"].mounts.values()}
    for role, attr in (("learner", "checkpoint_dir"), ("evaluator", "run_dir")):
        path = Path(getattr(a[role], attr))
        assert {src for t, (_, src) in svc[role].mounts.items()
                if Path(t) in (path, *path.parents)} <= report, role
    kind, folder = svc["keys"].mounts[str(deploy.parse(svc["keys"]).out)]
    assert kind == "bind"
    for name in ("compose", "swarm"):  # the CURVE keys, and metrics/ as metrics-NAME
        for secret, f in platform(name).secret_files.items():
            file = secret.removeprefix("metrics-")
            sub = Path(folder) / "metrics" if file != secret else Path(folder)
            assert Path(f) == sub / file, (name, secret)


def test_image_runs_as_a_user_and_never_contains_keys() -> None:
    """An image running as root, or the key set or .env baked into it or committed, leaks."""
    users = re.findall(r"^USER (\S+)", (ROOT / "Dockerfile").read_text(), re.M)
    assert users and users[-1] not in ("root", "0"), users
    assert {"keys", ".env"} <= set((ROOT / ".dockerignore").read_text().split())
    if shutil.which("git") and (ROOT / ".git").exists():  # nor are they ever committed
        for secret in (".env", "keys/actor.key_secret"):
            assert subprocess.run(["git", "check-ignore", "-q", secret], cwd=ROOT).returncode == 0


def test_swarm_smoke_uses_the_compose_smoke_settings() -> None:
    """swarm-smoke.sh's COLLOIDNAV_SET drifting from compose.smoke.toml tests other settings."""
    import tomllib

    text = (ROOT / "scripts" / "swarm-smoke.sh").read_text()
    parts = re.findall(r'^SMALL\+?="([^"]*)"', text, re.M)
    assigned = dict(a.split("=", 1) for a in "".join(parts).split(";"))
    toml = tomllib.loads((ROOT / "scripts" / "compose.smoke.toml").read_text())
    want = {f"{s}.{k}": v for s, keys in toml.items() for k, v in keys.items()}
    want["replay.min_size"] = parsed("compose+smoke")["replay"].min_size
    assert set(assigned) == set(want)
    for key, value in want.items():
        got = assigned[key]
        assert (got.split(",") if isinstance(value, list) else type(value)(got)) == value, key


# --- Kubernetes ------------------------------------------------------------------------------

def test_kustomize_renders_and_validates_offline() -> None:
    """A manifest the API server rejects, or a reference to a ConfigMap name without its hash."""
    kv = pytest.importorskip("kubernetes_validate")
    if shutil.which("kubectl") is None:
        pytest.skip("kubectl is not installed: the kustomize rendering is not checked")
    out = subprocess.run(["kubectl", "kustomize", str(deploy.K8S)], capture_output=True,
                         text=True, timeout=120, check=False,
                         env={**os.environ, "KUBECONFIG": os.devnull})  # no cluster needed
    assert out.returncode == 0, out.stderr
    rendered = [d for d in yaml.safe_load_all(out.stdout) if d]
    kinds, sources = deploy.by_kind(rendered), deploy.by_kind(deploy.k8s_sources())
    assert {k: set(v) for k, v in kinds.items() if k != "ConfigMap"} == {
        k: set(v) for k, v in sources.items() if k != "ConfigMap"}
    for d in rendered:
        assert d["kind"] == "Namespace" or d["metadata"]["namespace"] == "colloidnav"
        for version in ("1.29.0", kv.utils.latest_version()):
            kv.validate(d, version, strict=True)
    generated = set(kinds["ConfigMap"])
    for name in sources["ConfigMap"]:
        assert len([g for g in generated if re.fullmatch(rf"{name}-[a-z0-9]{{10}}", g)]) == 1
    for name, d in kinds["Deployment"].items():
        pod, source = (x["spec"]["template"]["spec"] for x in (d, sources["Deployment"][name]))
        refs = {v["configMap"]["name"] for v in pod.get("volumes", []) if "configMap" in v}
        refs |= {e["configMapRef"]["name"] for c in pod["containers"] for e in c.get("envFrom", [])}
        assert refs <= generated, name
        assert pod["containers"][0]["image"] == source["containers"][0]["image"], name


def test_kubernetes_network_policy_admits_exactly_the_connections_the_services_make() -> None:
    """A policy blocking a real connection (or its DNS lookup) stalls training; one too wide
    admits strangers, or lets a compromised pod reach anything it likes."""
    k8s = deploy.by_kind(deploy.k8s_sources())
    policies = list(k8s["NetworkPolicy"].values())
    pods = {n: deploy.pod(d["spec"]["template"]["metadata"]["labels"])
            for n, d in k8s["Deployment"].items()}
    actor = pods["actor"]["labels"]
    strangers = {"other app": deploy.pod({"app": "other"}),
                 "fake component": deploy.pod({"app.kubernetes.io/component": "actor"}),
                 "actor elsewhere": deploy.pod(actor, "elsewhere"),
                 "DNS elsewhere": deploy.pod({"k8s-app": "kube-dns"}, "elsewhere"),
                 "kube-system other": deploy.pod({"k8s-app": "metrics-server"}, "kube-system"),
                 "the internet": {"ip": "203.0.113.7"}}
    dns = {"cluster DNS": deploy.pod({"k8s-app": "kube-dns"}, "kube-system")}
    everyone = {**pods, **strangers, **dns}
    links = connections("kubernetes")
    dialers = {c for c, _, _ in links}  # every client dials its server by name
    ports = {(p, "TCP") for s in pods for p in deploy.listening("kubernetes", s)}
    ports |= {(22, "TCP"), (443, "TCP"), (53, "TCP"), (53, "UDP")}
    for dst in pods:  # ingress: who reaches each pod's port
        for port, protocol in ports:
            allowed = {s for s, src in everyone.items() if s != dst and deploy.policy_allows(
                policies, "Ingress", src, pods[dst], port, protocol)}
            want = {c for c, s, p in links if (s, p, "TCP") == (dst, port, protocol)}
            if (dst, port, protocol) == ("grafana", deploy.MONITORING_PORTS["grafana"], "TCP"):
                want = set(everyone) - {dst}  # the UI: open
            assert allowed == want, ("ingress", dst, port, protocol)
    in_namespace = {n: p for n, p in {**pods, **strangers}.items()
                    if p.get("namespace") == "colloidnav"}
    for src, pod in in_namespace.items():  # egress: what each pod reaches (strangers: nothing)
        for port, protocol in ports:
            allowed = {d for d, dst in everyone.items() if d != src and deploy.policy_allows(
                policies, "Egress", pod, dst, port, protocol)}
            want = {s for c, s, p in links if (c, p, "TCP") == (src, port, protocol)}
            if port == 53 and src in dialers:
                want |= set(dns)
            assert allowed == want, ("egress", src, port, protocol)


def test_kubernetes_claims_exist_and_single_node_claims_roll_out_by_recreate() -> None:
    """A claim nobody declares, or a rolling update waiting on a ReadWriteOnce volume: stuck."""
    k8s = deploy.by_kind(deploy.k8s_sources())
    claims = k8s["PersistentVolumeClaim"]
    for name, d in k8s["Deployment"].items():
        used = {v["persistentVolumeClaim"]["claimName"]
                for v in d["spec"]["template"]["spec"].get("volumes", [])
                if "persistentVolumeClaim" in v}
        assert used <= set(claims), name
        if any("ReadWriteOnce" in claims[c]["spec"]["accessModes"] for c in used):
            assert d["spec"].get("strategy", {}).get("type") == "Recreate", name


def test_kubernetes_pods_run_unprivileged() -> None:
    """A pod running as root or privileged turns a service's bug into the node's."""
    for name, d in deploy.by_kind(deploy.k8s_sources())["Deployment"].items():
        pod = d["spec"]["template"]["spec"]
        ctx = pod["securityContext"]
        assert ctx["runAsNonRoot"] is True and ctx["runAsUser"] > 0, name
        assert ctx["seccompProfile"]["type"] == "RuntimeDefault", name
        assert not pod.get("hostNetwork") and not pod.get("hostPID"), name
        assert pod.get("automountServiceAccountToken") is False, name  # no API credentials
        for c in pod["containers"] + pod.get("initContainers", []):
            sc = c["securityContext"]
            assert sc["allowPrivilegeEscalation"] is False and not sc.get("privileged"), name
            assert sc.get("readOnlyRootFilesystem") is True, name
            assert sc["capabilities"]["drop"] == ["ALL"] and sc.get("runAsUser", 1) != 0, name
            assert {"cpu", "memory"} <= set(c["resources"]["requests"]), name


# Variables naming a folder that a process writes to (caches, temporary files).
CACHE_VARS = ("NUMBA_CACHE_DIR", "MPLCONFIGDIR", "XDG_CACHE_HOME", "COLLOIDNAV_CACHE", "TMPDIR")


def test_kubernetes_pods_write_only_to_their_volumes() -> None:
    """On a read-only root file system a data folder, /tmp or a cache off the pod's writable
    volumes fails the service (numba would cache next to the package, matplotlib in $HOME)."""
    services, args = platform("kubernetes").services, parsed("kubernetes")
    for name, svc in services.items():
        writes = {"/tmp"}
        if svc.role:
            env = {**deploy.image_env(), **svc.env}
            assert {"NUMBA_CACHE_DIR", "MPLCONFIGDIR", "XDG_CACHE_HOME"} <= set(env), name
            writes |= {env[v] for v in CACHE_VARS if env.get(v)}
            if svc.role in STATE:
                writes.add(str(getattr(args[name], STATE[svc.role])))
        elif name == "prometheus":
            (data,) = [a.split("=", 1)[1] for a in svc.command
                       if a.startswith("--storage.tsdb.path=")]
            writes.add(data)
        elif name == "grafana":  # the official image's defaults (its grafana.ini)
            writes.add(svc.env.get("GF_PATHS_DATA") or "/var/lib/grafana")
            if "file" in (svc.env.get("GF_LOG_MODE") or "console file").split():
                writes.add(svc.env.get("GF_PATHS_LOGS") or "/var/log/grafana")
        else:
            pytest.fail(f"{name}: what does it write?")
        writable = [Path(t) for t, (kind, _) in svc.mounts.items()
                    if kind in ("claim", "emptyDir") and t not in svc.read_only]
        for path in map(Path, writes):
            assert path.is_absolute() and any(t == path or t in path.parents
                                              for t in writable), (name, path)
