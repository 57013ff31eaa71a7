"""The deployment files as their tools read them, and one model of every platform.

tests/test_compose_files.py checks the model; this module only reads the files:

* `docker_render`: `docker compose config` / `docker stack config` (they need no daemon).
* `schema_render`: the same for machines without the Docker CLI, as far as this project's
  files go: YAML anchors and merge keys, `${VAR}` / `${VAR:-default}` / `${VAR:?message}`
  from `env` alone, short syntax normalised to the long one (the shape of
  `docker compose config --format json`), override files merged into the first, paths made
  absolute against the project directory. On the way it checks what compose validates:
  known keys, an image or a build for every service, and every service, volume, network,
  secret and config a service names declared; a fault raises ComposeError, as the CLI exits
  non-zero. The tests check that it agrees with the real CLI wherever that is installed.
* `platform(name)`: compose (with its overrides), the Swarm stack or deploy/k8s as a
  `Platform`: what each container runs, its environment, the files it sees, its volumes,
  ports and probes, and how a host name it dials resolves.
* `policy_allows`: Kubernetes NetworkPolicy semantics, ingress and egress, for a pod (or an
  address outside the cluster) connecting to another.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import ipaddress
import json
import os
import re
import shlex
import shutil
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
K8S = ROOT / "deploy" / "k8s"
ROLES = ("replay", "learner", "actor", "evaluator")
MONITORING_PORTS = {"prometheus": 9090, "grafana": 3000}  # the official images' defaults
ENV = {"GRAFANA_ADMIN_PASSWORD": "not-a-default"}
FILES = {"compose": ["docker-compose.yml"],
         "compose+gpu": ["docker-compose.yml", "docker-compose.gpu.yml"],
         "compose+smoke": ["docker-compose.yml", "scripts/compose.smoke.yml"],
         "swarm": ["deploy/swarm/stack.yml"]}
PINNED = r"[\w./-]+:(?!latest@)[\w.-]+@sha256:[0-9a-f]{64}"
"""An image pulled from a registry: by tag (not `latest`) and by digest."""
DOCKER = bool(shutil.which("docker")) and subprocess.run(
    ["docker", "compose", "version"], capture_output=True, timeout=60).returncode == 0
# --- the schema fallback -------------------------------------------------------------------

TOP_KEYS = {"version", "name", "services", "networks", "volumes", "secrets", "configs"}
# The properties of a service in the Compose Specification.
SERVICE_KEYS_TEXT = """
    annotations attach blkio_config build cap_add cap_drop cgroup cgroup_parent command
    configs container_name cpu_count cpu_percent cpu_period cpu_quota cpu_rt_period
    cpu_rt_runtime cpu_shares cpus cpuset credential_spec depends_on deploy develop
    device_cgroup_rules devices dns dns_opt dns_search domainname entrypoint env_file
    environment expose extends external_links extra_hosts group_add healthcheck hostname
    image init ipc isolation labels links logging mac_address mem_limit mem_reservation
    mem_swappiness memswap_limit network_mode networks oom_kill_disable oom_score_adj pid
    pids_limit platform ports privileged profiles pull_policy read_only restart runtime
    scale secrets security_opt shm_size stdin_open stop_grace_period stop_signal storage_opt
    sysctls tmpfs tty ulimits user userns_mode uts volumes volumes_from working_dir"""
SERVICE_KEYS = frozenset(SERVICE_KEYS_TEXT.split())
CONDITIONS = {"service_started", "service_healthy", "service_completed_successfully"}
# Lists that override files extend (keyed by what identifies an entry); other lists replace.
MERGED_LISTS = {"ports": lambda p: (p.get("host_ip"), p.get("published"), p["target"]),
                "volumes": lambda v: v["target"], "secrets": lambda s: s["source"],
                "configs": lambda c: c["source"]}
VAR = re.compile(r"\$(?:(\$)|\{(\w+)(?:(:?[-?])([^}]*))?\}|(\w+))")


class ComposeError(ValueError):
    """What `docker compose config` would refuse."""


def interpolate(value: object, env: dict[str, str], where: str = "") -> object:
    if isinstance(value, dict):
        return {k: interpolate(v, env, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env, where) for v in value]
    if not isinstance(value, str):
        return value

    def sub(m: re.Match) -> str:
        dollar, name, op, arg, bare = m.groups()
        if dollar:
            return "$"
        name = name or bare
        got = env.get(name)
        unset = got is None or (got == "" and op and op.startswith(":"))
        if op and op.endswith("?") and unset:
            raise ComposeError(f"{where}: required variable {name} is missing a value: {arg}")
        if op and op.endswith("-") and unset:
            return arg
        return got or ""

    return VAR.sub(sub, value)


def _port(spec: object) -> dict:
    if isinstance(spec, dict):
        return {**spec, "target": int(spec["target"]),
                "published": None if spec.get("published") is None else str(spec["published"])}
    text, _, protocol = str(spec).partition("/")
    host_ip, published = None, None
    parts = text.rsplit(":", 2)
    if len(parts) == 3:
        host_ip, published, target = parts
        ipaddress.ip_address(host_ip.strip("[]") or "0.0.0.0")
    elif len(parts) == 2:
        published, target = parts
    else:
        (target,) = parts
    if published is not None and not re.fullmatch(r"\d+(-\d+)?", published):
        raise ComposeError(f"invalid published port {published!r} in {spec!r}")
    out = {"target": int(target), "published": published, "protocol": protocol or "tcp"}
    return {**out, "host_ip": host_ip} if host_ip else out


def _volume(spec: object, base: Path) -> dict:
    if isinstance(spec, str):
        source, _, rest = spec.partition(":")
        target, _, mode = rest.partition(":") if rest else (source, "", "")
        source = source if rest else ""
        kind = "bind" if source.startswith((".", "/", "~")) else "volume"
        spec = {"type": kind, "source": source, "target": target,
                **({"read_only": True} if "ro" in mode.split(",") else {})}
    if spec.get("type") == "bind":
        spec = {**spec, "source": str((base / Path(spec["source"]).expanduser()).resolve())}
    return spec


def _service(name: str, svc: dict, base: Path) -> dict:
    unknown = set(svc) - SERVICE_KEYS
    if unknown:
        raise ComposeError(f"services.{name}: additional properties {sorted(unknown)} not allowed")
    out = dict(svc)
    for key in ("command", "entrypoint"):
        if isinstance(out.get(key), str):
            out[key] = shlex.split(out[key])
    env = out.get("environment", {})
    if isinstance(env, list):
        env = dict(e.split("=", 1) if "=" in e else (e, None) for e in env)
    for k, v in env.items():
        if isinstance(v, dict | list):
            raise ComposeError(f"services.{name}.environment.{k}: unexpected type")
    out["environment"] = {k: str(v).lower() if isinstance(v, bool) else str(v)
                          for k, v in env.items() if v is not None}
    if "build" in out:
        build = {"context": out["build"]} if isinstance(out["build"], str) else dict(out["build"])
        if "context" in build:
            build["context"] = str((base / build["context"]).resolve())
        out["build"] = build
    deps = out.get("depends_on", {})
    out["depends_on"] = ({d: {"condition": "service_started"} for d in deps}
                         if isinstance(deps, list) else deps)
    for dep in out["depends_on"].values():
        if dep.get("condition", "service_started") not in CONDITIONS:
            raise ComposeError(f"services.{name}.depends_on: condition {dep['condition']!r}")
    out["ports"] = [_port(p) for p in out.get("ports", [])]
    out["volumes"] = [_volume(v, base) for v in out.get("volumes", [])]
    for key in ("secrets", "configs"):
        out[key] = [{"source": s} if isinstance(s, str) else s for s in out.get(key, [])]
    deploy = out.get("deploy", {})
    if "replicas" in deploy:
        try:
            deploy = {**deploy, "replicas": int(deploy["replicas"])}
        except ValueError:
            raise ComposeError(f"services.{name}.deploy.replicas: not a number") from None
    out["deploy"] = deploy
    return out


def _merge(a: object, b: object, key: str = "") -> object:
    if isinstance(a, dict) and isinstance(b, dict):
        return {k: _merge(a[k], b[k], k) if k in a and k in b else b.get(k, a.get(k))
                for k in {**a, **b}}
    if key in MERGED_LISTS and isinstance(a, list) and isinstance(b, list):
        ident = MERGED_LISTS[key]
        return list({ident(x): x for x in [*a, *b]}.values())
    return b


def _check(cfg: dict) -> None:
    declared = {kind: set(cfg.get(kind) or {}) for kind in ("volumes", "secrets", "configs")}
    networks = set(cfg.get("networks") or {}) | {"default"}
    for name, svc in cfg["services"].items():
        if not svc.get("image") and not svc.get("build"):
            raise ComposeError(f"service {name!r} has neither an image nor a build context")
        for dep in svc["depends_on"]:
            if dep not in cfg["services"]:
                raise ComposeError(f"service {name!r} depends on undefined service {dep!r}")
        named = {v["source"] for v in svc["volumes"] if v["type"] == "volume" and v["source"]}
        for kind, used in (("volumes", named), ("secrets", {s["source"] for s in svc["secrets"]}),
                           ("configs", {c["source"] for c in svc["configs"]})):
            if used - declared[kind]:
                raise ComposeError(f"service {name!r} refers to undefined {kind} {used}")
        if set(svc.get("networks") or ()) - networks:
            raise ComposeError(f"service {name!r} refers to an undefined network")


def schema_render(files: list[Path], env: dict[str, str], project_dir: Path | None = None,
                  ) -> dict:
    """The merged, interpolated, normalised configuration of `files` (first file first)."""
    base = project_dir or files[0].parent
    merged: dict = {}
    for path in files:
        raw = yaml.safe_load(path.read_text()) or {}
        raw = {k: v for k, v in raw.items() if not k.startswith("x-")}
        if set(raw) - TOP_KEYS:
            raise ComposeError(f"{path}: additional properties {sorted(set(raw) - TOP_KEYS)}")
        raw = interpolate(raw, env)
        raw["services"] = {n: _service(n, s or {}, base)
                           for n, s in (raw.get("services") or {}).items()}
        for kind in ("secrets", "configs"):
            for obj in (raw.get(kind) or {}).values():
                if "file" in obj:
                    obj["file"] = str((base / obj["file"]).resolve())
        merged = _merge(merged, raw)
    _check(merged)
    return merged


# --- docker itself, and the one of the two that this machine has ----------------------------

def docker_render(files: list[Path], env: dict[str, str], project_dir: Path | None = None) -> dict:
    """`docker compose config` (`docker stack config` for a stack): no daemon, no .env file."""
    if files[0].name == "stack.yml":
        cmd = ["docker", "stack", "config", *(a for f in files for a in ("-c", str(f)))]
    else:
        cmd = ["docker", "compose", "--env-file", os.devnull, "--profile", "*",
               *(["--project-directory", str(project_dir)] if project_dir else []),
               *(a for f in files for a in ("-f", str(f))), "config", "--format", "json"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False,
                         env={"PATH": os.environ["PATH"], "HOME": os.environ.get("HOME", "/"),
                              **env})
    if out.returncode:
        raise ComposeError(out.stderr)
    return yaml.safe_load(out.stdout)


VALIDATORS = {"docker": docker_render, "schema": schema_render}


@functools.cache
def _render(name: str, env: tuple, validator: str) -> dict:
    return VALIDATORS[validator]([ROOT / f for f in FILES[name]], dict(env))


def render_exactly(name: str, env: dict[str, str], validator: str | None = None) -> dict:
    """File set `name` (a key of FILES) with only `env` set: no .env file, no shell variables."""
    validator = validator or ("docker" if DOCKER else "schema")
    return _render(name, tuple(sorted(env.items())), validator)


def render(name: str, validator: str | None = None, **env: str) -> dict:
    """File set `name` with Grafana's password (which has no default) and `env` set."""
    return render_exactly(name, {**ENV, **env}, validator)


# --- one model of every platform ------------------------------------------------------------

@dataclass
class Service:
    image: str
    command: list[str]                # as given: what follows the image's entrypoint
    argv: list[str] | None = None     # the `colloidnav ...` command line it runs, if it does
    env: dict[str, str | None] = field(default_factory=dict)
    files: dict[str, str | None] = field(default_factory=dict)  # in the container; None: a key
    mounts: dict[str, tuple[str, str]] = field(default_factory=dict)  # target: (kind, source)
    missing: list[str] = field(default_factory=list)  # read-only inputs not in the repository
    published: list[tuple[str, int | None, int]] = field(default_factory=list)
    probes: set[int] = field(default_factory=set)
    healthcheck: bool = False
    waits_for: set[str] = field(default_factory=set)
    replicas: int = 1
    limits: dict[str, float] = field(default_factory=dict)    # "cpu": cores, "memory": bytes
    reserved: dict[str, float] = field(default_factory=dict)  # the same, set aside (requests)
    read_only: set[str] = field(default_factory=set)  # mount targets mounted read-only
    stop_grace_s: float = 10
    gpu: bool = False
    build: dict | None = None
    fixed_name: bool = False

    @property
    def role(self) -> str | None:
        return self.argv[0] if self.argv and self.argv[0] in ROLES else None


@dataclass
class Platform:
    services: dict[str, Service]
    resolve: Callable[[str, int], tuple[str, int] | None]  # dialled host:port -> (svc, port)
    discover: Callable[[str], str | None]  # DNS name answered with every replica -> service
    entry_ports: list[tuple[str, int]]     # (service, container port) reached from outside
    secret_files: dict[str, str] = field(default_factory=dict)


def image_default(instruction: str) -> list[str]:
    """The Dockerfile's ENTRYPOINT or CMD (exec form)."""
    return json.loads(re.findall(rf"^{instruction} (\[.*\])$",
                                 (ROOT / "Dockerfile").read_text(), re.M)[-1])


@functools.cache
def built_images() -> frozenset[str]:
    """The tags compose builds from this repository's Dockerfile (CPU and GPU)."""
    return frozenset(s["image"] for name in ("compose", "compose+gpu")
                     for s in render(name)["services"].values()
                     if (s.get("build") or {}).get("context") == str(ROOT))


def colloidnav_argv(image: str, entrypoint: list | None, command: list | None) -> list | None:
    """The arguments of `colloidnav` that a container of `image` runs (None: it runs none)."""
    if image not in built_images():
        return None
    full = (entrypoint or []) + (command or []) if entrypoint is not None else (
        image_default("ENTRYPOINT") + (command or image_default("CMD")))
    if full[:1] == ["colloidnav"]:
        return full[1:]
    if full[:2] == ["sh", "-c"]:  # a script: the colloidnav command it execs
        (line,) = re.findall(r"^\s*exec colloidnav (.*)$", full[2], re.M)
        return [a for a in shlex.split(line) if not a.startswith("$")]
    return None


def add_host_path(svc: Service, target: str, source: str, read_only: bool) -> None:
    """A host file or folder, mounted at `target`, as the container sees it."""
    path = Path(source)
    if path.is_file():
        svc.files[target] = path.read_text()
    elif path.is_dir():
        svc.files.update({f"{target}/{f.relative_to(path)}": f.read_text()
                          for f in path.rglob("*") if f.is_file()})
    elif read_only:
        svc.missing.append(source)


def cpus(value: str | float) -> float:
    """A CPU count: compose's "0.5" or 1, or a Kubernetes quantity ("500m", "2")."""
    text = str(value).strip()
    return int(text[:-1]) / 1000 if text.endswith("m") else float(text)


DOCKER_UNITS = {"b": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}
K8S_UNITS = {"Ki": 2**10, "Mi": 2**20, "Gi": 2**30, "Ti": 2**40,
             "k": 10**3, "M": 10**6, "G": 10**9, "T": 10**12}


def memory_bytes(value: str | int, kubernetes: bool = False) -> int:
    """Bytes of a memory size: docker's "6g", "512m", "6442450944"; Kubernetes's "4Gi"."""
    number, unit = re.fullmatch(r"([\d.]+)\s*([A-Za-z]*)", str(value).strip()).groups()
    if kubernetes:
        return int(float(number) * (K8S_UNITS[unit] if unit else 1))
    return int(float(number) * DOCKER_UNITS[(unit.lower() or "b").removesuffix("b") or "b"])


def quantities(resources: dict, kubernetes: bool = False) -> dict[str, float]:
    """{"cpu": cores, "memory": bytes} of a limits/reservations (requests) block; unset or 0
    (no limit) left out."""
    out = {}
    for key, value in (resources or {}).items():
        key = key.removesuffix("s")  # compose's "cpus"
        if key in ("cpu", "memory") and str(value).strip():
            out[key] = cpus(value) if key == "cpu" else memory_bytes(value, kubernetes)
    return {k: v for k, v in out.items() if v}


def image_env() -> dict[str, str]:
    """The variables the Dockerfile's ENV instructions set in the colloidnav image."""
    text = re.sub(r"\\\n", " ", (ROOT / "Dockerfile").read_text())
    return dict(pair.split("=", 1) for line in re.findall(r"^ENV (.*)$", text, re.M)
                for pair in shlex.split(line) if "=" in pair)


def seconds(duration: str | int) -> float:
    """A compose duration ("2m0s", "30s") or a number of seconds."""
    units = {"h": 3600, "m": 60, "s": 1, "ms": 1e-3}
    return sum(int(n) * units[u] for n, u in re.findall(r"(\d+)(ms|h|m|s)", str(duration)))


def compose_platform(cfg: dict, swarm: bool) -> Platform:
    """The model of a rendered compose or stack file (docker_render or schema_render)."""
    services = {}
    for name, s in cfg["services"].items():
        build = s.get("build") and {"context": s["build"]["context"], "args": s["build"].get(
            "args", {}), "dockerfile": s["build"].get("dockerfile", "Dockerfile")}
        svc = services[name] = Service(image=s.get("image") or "", command=s.get("command") or [],
                                       build=build, fixed_name="container_name" in s)
        svc.argv = colloidnav_argv(svc.image, s.get("entrypoint"), s.get("command"))
        svc.env = {k: str(v) for k, v in (s.get("environment") or {}).items() if v is not None}
        for v in s.get("volumes") or []:
            svc.mounts[v["target"]] = (v["type"], v.get("source", ""))
            if v.get("read_only"):
                svc.read_only.add(v["target"])
            if v["type"] == "bind":
                add_host_path(svc, v["target"], v["source"], bool(v.get("read_only")))
        svc.files.update({sec.get("target") or f"/run/secrets/{sec['source']}": None
                          for sec in s.get("secrets") or []})
        for c in s.get("configs") or []:
            add_host_path(svc, c.get("target") or f"/{c['source']}",
                          cfg["configs"][c["source"]]["file"], True)
        svc.published = [(p.get("host_ip") or "0.0.0.0",
                          int(p["published"]) if p.get("published") else None, int(p["target"]))
                         for p in s.get("ports") or []]
        hc = s.get("healthcheck") or {}
        test = ["CMD-SHELL", hc["test"]] if isinstance(hc.get("test"), str) else hc.get("test")
        svc.healthcheck = bool(test) and test[0] != "NONE" and not hc.get("disable")
        # The ports it checks: by URL, or by connecting (an HTTPS endpoint wants a certificate).
        found = re.findall(r"https?://[\w.-]+:(\d+)|\('[\w.-]+', (\d+)\)", " ".join(test or []))
        svc.probes = {int(port) for pair in found for port in pair if port}
        svc.waits_for = {d for d, c in (s.get("depends_on") or {}).items()
                         if c.get("condition") == "service_healthy"}
        deploy = s.get("deploy") or {}
        svc.replicas = int(deploy.get("replicas", 1))
        resources = deploy.get("resources") or {}
        svc.limits = quantities(resources.get("limits"))
        svc.reserved = quantities(resources.get("reservations"))
        svc.gpu = any("gpu" in d.get("capabilities", [])
                      for d in (resources.get("reservations") or {}).get("devices") or [])
        svc.stop_grace_s = seconds(s.get("stop_grace_period", "10s"))

    def resolve(host: str, port: int) -> tuple[str, int] | None:
        host = host.removeprefix("tasks.") if swarm else host
        return (host, port) if host in services else None

    def discover(host: str) -> str | None:  # compose: every replica; swarm: tasks.X or dnsrr
        name = host.removeprefix("tasks.") if swarm else host
        if name not in services:
            return None
        mode = (cfg["services"][name].get("deploy") or {}).get("endpoint_mode")
        return name if not swarm or host.startswith("tasks.") or mode == "dnsrr" else None

    return Platform(services, resolve, discover,
                    [(n, t) for n, s in services.items() for _, _, t in s.published],
                    {n: s["file"] for n, s in (cfg.get("secrets") or {}).items()})


def load_all(path: Path) -> list[dict]:
    return [d for d in yaml.safe_load_all(path.read_text()) if d]


def k8s_sources() -> list[dict]:
    """deploy/k8s as `kubectl kustomize` renders it, read without kubectl: the resources, and
    one ConfigMap per configMapGenerator entry (under its unhashed name)."""
    kust = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    docs = [d for rel in kust["resources"] for d in load_all(K8S / rel)]
    for gen in kust["configMapGenerator"]:
        data = {Path(f).name: (K8S / f).read_text() for f in gen.get("files", [])}
        for env_file in gen.get("envs", []):
            lines = (K8S / env_file).read_text().splitlines()
            data.update(line.split("=", 1) for line in lines if line and line[0] != "#")
        docs.append({"apiVersion": "v1", "kind": "ConfigMap", "data": data,
                     "metadata": {"name": gen["name"], "namespace": kust["namespace"]}})
    images = {i["name"]: f"{i.get('newName', i['name'])}:{i.get('newTag', 'latest')}"
              for i in kust.get("images", [])}
    for d in docs:
        for c in d.get("spec", {}).get("template", {}).get("spec", {}).get("containers", []):
            c["image"] = images.get(c["image"], c["image"])
    return docs


def by_kind(docs: list[dict]) -> dict[str, dict[str, dict]]:
    kinds: dict[str, dict[str, dict]] = {}
    for d in docs:
        kinds.setdefault(d["kind"], {})[d["metadata"]["name"]] = d
    return kinds


def k8s_platform() -> Platform:
    """The model of deploy/k8s: Deployments, resolved through their Services."""
    kinds = by_kind(k8s_sources())
    cms, services, pods = kinds["ConfigMap"], {}, {}
    for name, d in kinds["Deployment"].items():
        pod = d["spec"]["template"]["spec"]
        (c,) = pod["containers"]
        svc = services[name] = Service(image=c["image"], command=c.get("args", []))
        svc.argv = colloidnav_argv(c["image"], c.get("command"), c.get("args"))
        for ref in c.get("envFrom", []):
            svc.env.update(cms[ref["configMapRef"]["name"]]["data"])
        svc.env.update({e["name"]: e.get("value") for e in c.get("env", [])})
        volumes = {v["name"]: v for v in pod.get("volumes", [])}
        for m in c.get("volumeMounts", []):
            v, path = volumes[m["name"]], m["mountPath"]
            if "configMap" in v:
                svc.files.update({f"{path}/{k}": text for k, text in
                                  cms[v["configMap"]["name"]]["data"].items()})
            elif "secret" in v:
                items = v["secret"].get("items") or [{"path": "*"}]  # "*": the whole Secret
                svc.files.update({f"{path}/{i['path']}": None for i in items})
            elif "persistentVolumeClaim" in v:
                svc.mounts[path] = ("claim", v["persistentVolumeClaim"]["claimName"])
            elif "emptyDir" in v:
                svc.mounts[path] = ("emptyDir", m["name"])
            if m.get("readOnly") and ("persistentVolumeClaim" in v or "emptyDir" in v):
                svc.read_only.add(path)
        ports = {p.get("name"): p["containerPort"] for p in c.get("ports", [])}
        probes = [c[k][kind]["port"] for k in ("readinessProbe", "livenessProbe")
                  for kind in ("httpGet", "tcpSocket") if kind in c.get(k, {})]
        svc.probes = {ports.get(p, p) for p in probes}
        svc.healthcheck = "readinessProbe" in c
        svc.replicas = d["spec"].get("replicas", 1)
        svc.limits = quantities(c.get("resources", {}).get("limits"), kubernetes=True)
        svc.reserved = quantities(c.get("resources", {}).get("requests"), kubernetes=True)
        svc.stop_grace_s = pod.get("terminationGracePeriodSeconds", 30)
        pods[name] = (d["spec"]["template"]["metadata"]["labels"], ports)

    def backend(host: str) -> tuple[dict, str] | None:
        for suffix in (".colloidnav.svc.cluster.local", ".colloidnav.svc", ".colloidnav"):
            host = host.removesuffix(suffix)
        s = kinds["Service"].get(host)
        chosen = [n for n, (labels, _) in pods.items()
                  if s and s["spec"]["selector"].items() <= labels.items()]
        return (s, chosen[0]) if len(chosen) == 1 else None

    def resolve(host: str, port: int) -> tuple[str, int] | None:
        if not (found := backend(host)):
            return None
        s, name = found
        if s["spec"].get("clusterIP") == "None":  # headless: A records of the pods themselves
            return name, port
        target = next((p.get("targetPort", port) for p in s["spec"]["ports"] if p["port"] == port),
                      None)
        return None if target is None else (name, pods[name][1].get(target, target))

    def discover(host: str) -> str | None:
        found = backend(host)
        return found[1] if found and found[0]["spec"].get("clusterIP") == "None" else None

    entry = [resolve(n, p["port"]) for n, s in kinds["Service"].items() for p in s["spec"]["ports"]]
    return Platform(services, resolve, discover, [e for e in entry if e])


@functools.cache
def platform(name: str, **env: str) -> Platform:
    """A key of FILES or "kubernetes", with the compose variables `env` set."""
    return k8s_platform() if name == "kubernetes" else compose_platform(
        render(name, **env), swarm=name == "swarm")


@contextlib.contextmanager
def container_env(svc: Service) -> Iterator[None]:
    """os.environ with the container's COLLOIDNAV_* variables, and no others."""
    with pytest.MonkeyPatch.context() as mp:
        for var in [v for v in os.environ if v.startswith("COLLOIDNAV_")]:
            mp.delenv(var)
        for var, value in svc.env.items():
            if value is not None:
                mp.setenv(var, value)
        yield


def parse(svc: Service) -> argparse.Namespace:
    """`svc`'s command line as the real `colloidnav` CLI parses it, in the container's env."""
    from colloidnav.services.cli import build_parser

    with container_env(svc):
        return build_parser(svc.argv[0]).parse_args(svc.argv)


@functools.cache
def parsed(name: str) -> dict[str, argparse.Namespace]:
    return {n: parse(s) for n, s in platform(name).services.items() if s.role}


def endpoint(address: str) -> tuple[str, int]:
    host, port = re.fullmatch(r"tcp://([\w.*-]+):(\d+)", address).groups()
    return host, int(port)


def listening(name: str, svc_name: str) -> set[int]:
    """The ports a service of platform `name` listens on (its --bind and its metrics)."""
    if svc_name in MONITORING_PORTS:
        return {MONITORING_PORTS[svc_name]}
    a = parsed(name)[svc_name]
    return {a.metrics_port} | ({endpoint(a.bind)[1]} if getattr(a, "bind", None) else set())


def connections(name: str) -> set[tuple[str, str, int]]:
    """(client, server, container port) of every ZeroMQ link, scrape and Grafana query."""
    p, out = platform(name), set()
    for client, a in parsed(name).items():
        for flag in ("replay", "learner"):
            if getattr(a, flag, None):
                server = p.resolve(*endpoint(getattr(a, flag)))
                assert server, f"{client} --{flag} {getattr(a, flag)}: no such service"
                assert p.services[server[0]].role == flag, (client, flag, server)
                out.add((client, *server))
    for job in scrape_config(name)["scrape_configs"]:
        for static in job.get("static_configs", []):
            for target in static["targets"]:
                host, port = target.rsplit(":", 1)
                server = p.resolve(host, int(port))
                assert server, (job["job_name"], target)
                out.add(("prometheus", *server))
        for sd in job.get("dns_sd_configs", []):
            for dns in sd["names"]:
                found = p.discover(dns)
                assert found, f"{dns} does not list every replica"
                out.add(("prometheus", found, sd["port"]))
    for ds in grafana_files(name, "datasources/", "datasources"):
        host, port = re.fullmatch(r"https?://([\w.-]+):(\d+)/?", ds["url"]).groups()
        server = p.resolve(host, int(port))
        assert server, f"Grafana's datasource {ds['url']}: no such service"
        out.add(("grafana", *server))
    return out


def scrape_config(name: str) -> dict:
    """The file Prometheus loads: the one mounted where its --config.file points."""
    prometheus = platform(name).services["prometheus"]
    (path,) = [a.split("=", 1)[1] for a in prometheus.command if a.startswith("--config.file=")]
    return yaml.safe_load(prometheus.files[path])


def grafana_files(name: str, folder: str, key: str) -> list[dict]:
    """The entries under `key` of Grafana's provisioning files in `folder` (datasources/...)."""
    files = platform(name).services["grafana"].files
    return [entry for path, text in files.items()
            if path.startswith(f"/etc/grafana/provisioning/{folder}")
            for entry in yaml.safe_load(text)[key]]


# --- NetworkPolicy semantics ----------------------------------------------------------------

def label_selects(selector: dict, labels: dict[str, str]) -> bool:
    """Does a Kubernetes label selector pick a pod with `labels`?"""
    if not selector.get("matchLabels", {}).items() <= labels.items():
        return False
    ops = {"In": lambda v, e: v in e["values"], "NotIn": lambda v, e: v not in e["values"],
           "Exists": lambda v, e: v is not None, "DoesNotExist": lambda v, e: v is None}
    return all(ops[e["operator"]](labels.get(e["key"]), e)
               for e in selector.get("matchExpressions", []))


def pod(labels: dict[str, str], namespace: str = "colloidnav",
        namespace_labels: dict[str, str] | None = None) -> dict:
    """A pod as NetworkPolicy sees it (its namespace carries kubernetes.io/metadata.name)."""
    return {"labels": labels, "namespace": namespace,
            "namespace_labels": {"kubernetes.io/metadata.name": namespace,
                                 **(namespace_labels or {})}}


def peer_matches(peer: dict, other: dict, namespace: str) -> bool:
    """Does a policy's peer (`from` / `to` entry) of a policy in `namespace` pick `other`, a
    pod() or {"ip": address} outside the cluster?"""
    if "ipBlock" in peer:
        block = peer["ipBlock"]
        ip = other.get("ip") and ipaddress.ip_address(other["ip"])
        return bool(ip) and ip in ipaddress.ip_network(block["cidr"]) and not any(
            ip in ipaddress.ip_network(e) for e in block.get("except", []))
    if "labels" not in other:
        return False
    in_namespace = (label_selects(peer["namespaceSelector"], other["namespace_labels"])
                    if "namespaceSelector" in peer else other["namespace"] == namespace)
    return in_namespace and label_selects(peer.get("podSelector", {}), other["labels"])


def port_matches(rule_ports: list[dict] | None, port: int, protocol: str) -> bool:
    return not rule_ports or any(
        p.get("protocol", "TCP") == protocol and (
            p.get("port") is None or p["port"] == port
            or (p.get("endPort") is not None and p["port"] <= port <= p["endPort"]))
        for p in rule_ports)


def policy_allows(policies: list[dict], direction: str, src: dict, dst: dict, port: int,
                  protocol: str = "TCP") -> bool:
    """NetworkPolicy semantics, one side of a connection from `src` to `dst`:port: "Ingress",
    do `dst`'s policies admit it; "Egress", do `src`'s let it out. A pod no policy of that
    direction selects is open that way; traffic is allowed if any applying rule admits it."""
    own, other, rules, peers = ((dst, src, "ingress", "from") if direction == "Ingress"
                                else (src, dst, "egress", "to"))
    if "labels" not in own:  # outside the cluster: no policy of this namespace applies
        return True

    def types(spec: dict) -> list[str]:
        return spec.get("policyTypes") or ["Ingress", *(["Egress"] if "egress" in spec else [])]

    applying = [p["spec"] for p in policies
                if p["metadata"].get("namespace", "colloidnav") == own["namespace"]
                and direction in types(p["spec"]) and label_selects(p["spec"]["podSelector"],
                                                                     own["labels"])]
    return not applying or any(
        (not rule.get(peers) or any(peer_matches(peer, other, own["namespace"])
                                    for peer in rule[peers]))
        and port_matches(rule.get("ports"), port, protocol)
        for spec in applying for rule in spec.get(rules, []))


def ingress_allowed(policies: list[dict], dst: dict, src: dict, port: int) -> bool:
    """May a pod labelled `src` reach one labelled `dst`:port (TCP), both in the namespace?"""
    return policy_allows(policies, "Ingress", pod(src), pod(dst), port)
