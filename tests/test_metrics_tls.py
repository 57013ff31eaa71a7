"""HTTPS with client certificates for the metrics endpoints, on real loopback sockets: the
certificates `colloidnav keys` makes, who may scrape, the bind rules, the launcher and the
generated Prometheus configuration."""

from __future__ import annotations

import argparse
import json
import socket
import ssl
import time
import urllib.request
from pathlib import Path

import pytest
import yaml
from prometheus_client import CollectorRegistry, Counter

from colloidnav.common.cliutil import UsageError
from colloidnav.common.metrics import scrape, serve_metrics
from colloidnav.common.wire import keys as k
from colloidnav.common.wire import metrics_certs as mc
from colloidnav.services.cli import main

from conftest import train_args


@pytest.fixture(scope="module")
def key_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("keys")
    assert main(["keys", "--out", str(out), "--force"]) == 0
    return out


@pytest.fixture(scope="module")
def endpoint(key_set: Path) -> str:
    """A TLS endpoint serving one counter: its URL."""
    registry = CollectorRegistry()
    Counter("tls_test_scrapes", "a counter", registry=registry).inc(3)
    port = serve_metrics(0, registry, "127.0.0.1", tls=mc.server_context(mc.metrics_dir(key_set)))
    return f"https://127.0.0.1:{port}/metrics"



def client(key_set: Path) -> ssl.SSLContext:
    return mc.client_context(mc.metrics_dir(key_set))


def handshake(url: str, ctx: ssl.SSLContext) -> bytes:
    """A GET over TLS with `ctx`: the reply's first bytes (an SSLError where refused)."""
    host, port = url.split("/")[2].split(":")
    with socket.create_connection((host, int(port)), timeout=5) as raw, \
            ctx.wrap_socket(raw, server_hostname=mc.SERVER_NAME) as conn:
        conn.sendall(b"GET /metrics HTTP/1.0\r\n\r\n")
        return conn.recv(64)


# --- the certificates -----------------------------------------------------------------------

def test_keys_writes_the_metrics_certificates_with_the_ca_key_outside(key_set: Path) -> None:
    folder = mc.metrics_dir(key_set)
    assert sorted(p.name for p in folder.iterdir()) == sorted(mc.MODES)
    for name, mode in mc.MODES.items():
        assert (folder / name).stat().st_mode & 0o777 == mode, name
    assert (key_set / mc.CA_KEY).stat().st_mode & 0o777 == 0o600
    assert not (key_set / mc.CA_KEY).is_relative_to(folder)  # never mounted with metrics/
    assert mc.has_metrics_certs(key_set)
    k.check_key_set(key_set)  # the CURVE set beside it is whole


def test_an_old_key_set_without_metrics_certificates_still_loads_and_can_get_them(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    k.make_key_set(tmp_path)  # as a key set of an earlier version (and train's own) is
    assert not mc.has_metrics_certs(tmp_path)
    k.check_key_set(tmp_path)
    k.load_client(tmp_path, "actor", "replay")
    secrets = {p.name: p.read_bytes() for p in tmp_path.glob("*.key_secret")}
    assert main(["keys", "metrics", "--out", str(tmp_path)]) == 0
    assert mc.has_metrics_certs(tmp_path)
    assert {p.name: p.read_bytes() for p in tmp_path.glob("*.key_secret")} == secrets
    assert main(["keys", "metrics", "--out", str(tmp_path)]) == 2  # there already
    assert "--force" in capsys.readouterr().err
    assert main(["keys", "metrics", "--out", str(tmp_path / "none")]) == 2


def test_missing_certificates_are_a_one_line_user_error(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture) -> None:
    code = main(["replay", "--metrics-tls", str(tmp_path), "--bind", "tcp://127.0.0.1:0"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "server.crt" in err, err


# --- who may scrape -------------------------------------------------------------------------

def test_a_scrape_with_the_client_certificate_reads_the_metrics(key_set: Path,
                                                                endpoint: str) -> None:
    assert scrape(endpoint, 5.0, client(key_set))["tls_test_scrapes_total"] == [({}, 3.0)]
    # By address, as DNS discovery finds endpoints: checked under the one server name.
    other = endpoint.replace("127.0.0.1", "localhost")
    assert scrape(other, 5.0, client(key_set))["tls_test_scrapes_total"] == [({}, 3.0)]


def test_without_a_client_certificate_the_handshake_is_refused(key_set: Path,
                                                               endpoint: str) -> None:
    ctx = ssl.create_default_context(cafile=str(mc.metrics_dir(key_set) / mc.CA))
    with pytest.raises(OSError):  # TLS 1.3: the alert "certificate required", or the EOF
        handshake(endpoint, ctx)


@pytest.mark.parametrize("who", ["the server's certificate", "another key set's client"])
def test_no_other_certificate_is_admitted(key_set: Path, endpoint: str, tmp_path: Path,
                                          who: str) -> None:
    """The server certificate is for serving only; another CA's client is a stranger."""
    ctx = ssl.create_default_context(cafile=str(mc.metrics_dir(key_set) / mc.CA))
    if who == "the server's certificate":
        folder, cert, key = mc.metrics_dir(key_set), mc.SERVER_CERT, mc.SERVER_KEY
    else:
        mc.make_metrics_certs(tmp_path)
        folder, cert, key = mc.metrics_dir(tmp_path), mc.CLIENT_CERT, mc.CLIENT_KEY
    ctx.load_cert_chain(str(folder / cert), str(folder / key))
    with pytest.raises(OSError):
        handshake(endpoint, ctx)


def test_plain_http_against_the_tls_port_fails(endpoint: str) -> None:
    with pytest.raises(OSError):
        urllib.request.urlopen(endpoint.replace("https", "http"), timeout=5).read()


def test_the_scraper_refuses_an_endpoint_of_another_key_set(key_set: Path,
                                                            tmp_path: Path) -> None:
    mc.make_metrics_certs(tmp_path)
    registry = CollectorRegistry()
    port = serve_metrics(0, registry, "127.0.0.1",
                         tls=mc.server_context(mc.metrics_dir(tmp_path)))
    with pytest.raises(ssl.SSLError, match="CERTIFICATE_VERIFY_FAILED"):
        scrape(f"https://127.0.0.1:{port}/metrics", 5.0, client(key_set))


def test_a_silent_connection_holds_up_no_scrape(key_set: Path, endpoint: str) -> None:
    """The handshake is not in the accepting thread: one idle client blocks nobody."""
    host, port = endpoint.split("/")[2].split(":")
    with socket.create_connection((host, int(port))):
        start = time.monotonic()
        assert scrape(endpoint, 3.0, client(key_set))["tls_test_scrapes_total"]
        assert time.monotonic() - start < 2.0


# --- where an endpoint may bind -------------------------------------------------------------

def bind_args(**given: object) -> argparse.Namespace:
    return argparse.Namespace(**{"metrics_addr": "0.0.0.0", "metrics_public": False,
                                 "insecure": False, "metrics_tls": None, **given})


def test_tls_endpoints_may_bind_any_address_and_plain_ones_need_metrics_public() -> None:
    k.check_metrics_bind(bind_args(metrics_tls=Path("metrics")))
    k.check_metrics_bind(bind_args(metrics_public=True))
    k.check_metrics_bind(bind_args(metrics_addr="127.0.0.1"))
    with pytest.raises(UsageError, match="--metrics-tls"):
        k.check_metrics_bind(bind_args())


def test_every_service_takes_metrics_tls_from_its_flag_or_environment(monkeypatch) -> None:
    from colloidnav.services.cli import build_parser

    for role in ("replay", "learner", "actor", "evaluator"):
        a = build_parser(role).parse_args([role, "--metrics-tls", "/m"])
        assert a.metrics_tls == Path("/m"), role
    monkeypatch.setenv("COLLOIDNAV_METRICS_TLS", "/run/secrets/metrics")
    assert build_parser("actor").parse_args(["actor"]).metrics_tls == Path(
        "/run/secrets/metrics")


# --- the launcher and the Prometheus configuration ------------------------------------------

def test_train_with_a_tls_key_set_serves_and_reads_every_endpoint_over_tls(
        key_set: Path, tmp_path: Path) -> None:
    from colloidnav.services.launcher.train import Launcher

    launcher = Launcher(train_args(tmp_path / "run", "--keys", str(key_set)))
    try:
        folder = str(mc.metrics_dir(key_set))
        for child in launcher.children:
            assert child.args[child.args.index("--metrics-tls") + 1] == folder, child.name
        assert launcher.join_command().endswith(f"--metrics-tls {folder}")
        assert launcher.meter.tls is not None and launcher.scheme == "https"
    finally:
        launcher.lock.release()
    plain = Launcher(train_args(tmp_path / "plain"))  # its own key set: plain, on loopback
    try:
        assert all("--metrics-tls" not in c.args for c in plain.children)
        assert plain.meter.tls is None and not mc.has_metrics_certs(plain.keys_dir)
    finally:
        plain.lock.release()


def test_the_generated_prometheus_config_scrapes_over_tls(key_set: Path,
                                                          tmp_path: Path) -> None:
    from colloidnav.services.prometheus_config import run_tls, scrape_config

    folder = mc.metrics_dir(key_set)
    (job,) = yaml.safe_load(scrape_config("t.json", "5s", folder))["scrape_configs"]
    assert job["scheme"] == "https"
    assert job["tls_config"] == {"ca_file": str(folder / "ca.crt"),
                                 "cert_file": str(folder / "client.crt"),
                                 "key_file": str(folder / "client.key"),
                                 "server_name": mc.SERVER_NAME, "insecure_skip_verify": False}
    (plain,) = yaml.safe_load(scrape_config("t.json", "5s"))["scrape_configs"]
    assert "scheme" not in plain and "tls_config" not in plain
    # A run's own targets: TLS where its run.json says its endpoints serve it.
    (tmp_path / "prometheus").mkdir()
    targets = str(tmp_path / "prometheus" / "targets.json")
    assert run_tls(targets) is None and run_tls("runs/*/prometheus/targets.json") is None
    (tmp_path / "run.json").write_text(json.dumps({"metrics_tls": str(folder)}))
    assert run_tls(targets) == folder
