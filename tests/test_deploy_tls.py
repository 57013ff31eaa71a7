"""The deployment files (compose and its overrides, Swarm, Kubernetes) serve every metrics
endpoint over HTTPS with client certificates, Prometheus scrapes it with the key set's client
certificate, and every image they pull from a registry is pinned by digest."""

from __future__ import annotations

import re
from pathlib import Path

import compose_schema as deploy
import pytest
import yaml
from compose_schema import ROOT, parsed, platform, scrape_config

from colloidnav.common.wire.metrics_certs import (
    CA_KEY,
    CLIENT_FILES,
    SERVER_FILES,
    SERVER_NAME,
)

PLATFORMS = [*deploy.FILES, "kubernetes"]
# Every file that names an image, as a user runs it.
IMAGE_FILES = ["docker-compose.yml", "docker-compose.gpu.yml", "scripts/compose.smoke.yml",
               "deploy/swarm/stack.yml", *(f"deploy/k8s/{p.name}" for p in
                                           sorted((ROOT / "deploy" / "k8s").glob("*.yaml")))]


@pytest.mark.parametrize("name", PLATFORMS)
def test_every_endpoint_serves_tls_with_exactly_its_certificate(name: str) -> None:
    """A service without --metrics-tls serves plain HTTP to the network; one holding the
    client's key or the CA's could read (or mint a reader for) every other endpoint."""
    for svc_name, a in parsed(name).items():
        assert a.metrics_tls is not None and not a.metrics_public, svc_name
        held = {Path(f).name for f in platform(name).services[svc_name].files
                if Path(f).parent == a.metrics_tls}
        assert held == set(SERVER_FILES), svc_name
    for svc_name, svc in platform(name).services.items():
        names = {Path(f).name for f in svc.files}
        if svc_name != "prometheus":
            assert not {"client.key", CA_KEY.name} & names, svc_name


@pytest.mark.parametrize("name", PLATFORMS)
def test_prometheus_scrapes_every_job_with_the_client_certificate(name: str) -> None:
    """A job over plain HTTP, or with files Prometheus does not hold: every target down;
    verification skipped: anyone could pose as an endpoint."""
    prometheus = platform(name).services["prometheus"]
    for job in scrape_config(name)["scrape_configs"]:
        tls = job.get("tls_config") or {}
        assert job.get("scheme") == "https", job["job_name"]
        assert tls.get("server_name") == SERVER_NAME and not tls.get("insecure_skip_verify")
        files = [tls["ca_file"], tls["cert_file"], tls["key_file"]]
        assert [Path(f).name for f in files] == list(CLIENT_FILES), job["job_name"]
        assert set(files) <= set(prometheus.files), (job["job_name"], files)
    assert "server.key" not in {Path(f).name for f in prometheus.files}


def test_the_key_files_reach_prometheus_as_its_user_reads_them() -> None:
    """Compose mounts the files as they are (owner 1000, client.key 0640): Prometheus's user
    reads them through the key set's group; Swarm and Kubernetes set owner and mode."""
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    assert compose["services"]["prometheus"]["group_add"] == ["1000"]
    stack = deploy.render("swarm")["services"]["prometheus"]
    assert {(s["uid"], s["gid"]) for s in stack["secrets"]} == {("65534", "65534")}
    k8s = deploy.by_kind(deploy.k8s_sources())["Deployment"]["prometheus"]
    pod = k8s["spec"]["template"]["spec"]
    (tls,) = [v for v in pod["volumes"] if v["name"] == "metrics-tls"]
    assert tls["secret"]["defaultMode"] == 0o440 and pod["securityContext"]["fsGroup"] == 65534


def images_named(path: Path) -> list[str]:
    """Every image a file names, `${VAR:-default}` read as its default."""
    text = path.read_text()
    found = re.findall(r"^\s*-?\s*image:\s*[\"']?([^\s\"'#]+)", text, re.M)
    return [re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", image) for image in found]


def test_every_image_pulled_from_a_registry_is_pinned_by_digest() -> None:
    """A tag can be moved to other contents; a digest names the bytes. The images built here
    (colloidnav's, the smoke test's Prometheus) are exempt."""
    built = set(deploy.built_images()) | {
        s["image"] for s in deploy.render("compose+smoke")["services"].values()
        if s.get("build")} | {"colloidnav"}  # deploy/k8s: kustomization.yaml's `images`
    named = {f: images_named(ROOT / f) for f in IMAGE_FILES}
    assert {"prom/prometheus", "grafana/grafana"} <= {
        i.split(":")[0] for images in named.values() for i in images}
    for file, images in named.items():
        for image in images:
            assert image in built or re.fullmatch(deploy.PINNED, image), (file, image)
    for name in PLATFORMS:  # and as the tools read them
        for svc_name, svc in platform(name).services.items():
            assert svc.image in built or re.fullmatch(deploy.PINNED, svc.image), svc_name


def test_the_pinned_images_are_the_same_everywhere() -> None:
    """Compose, Swarm and Kubernetes drifting apart run different monitoring."""
    pinned = {i for f in IMAGE_FILES for i in images_named(ROOT / f)
              if re.fullmatch(deploy.PINNED, i)}
    assert len({i.split(":")[0] for i in pinned}) == len(pinned), sorted(pinned)
    example = (ROOT / ".env.example").read_text()
    assert set(re.findall(r"^# (?:PROMETHEUS|GRAFANA)_IMAGE=(\S+)$", example, re.M)) == pinned
