"""Prometheus helpers: every service serves its own /metrics on its own port.

Every service's registry also carries `colloidnav_build_info{version, protocol} 1` and the
standard `process_*` metrics (`process_start_time_seconds` tells restarts apart):
`register_service_metrics` adds both. An endpoint serves plain HTTP, or HTTPS admitting only
clients with a certificate of the key set's metrics CA (common.wire.metrics_certs).
"""

from __future__ import annotations

import http.client
import socket
import ssl
import threading
import urllib.parse
from pathlib import Path
from typing import Any
from wsgiref.simple_server import WSGIRequestHandler, make_server

from prometheus_client import (
    REGISTRY,
    CollectorRegistry,
    Gauge,
    ProcessCollector,
    make_wsgi_app,
    start_http_server,
)
from prometheus_client.exposition import ThreadingWSGIServer

from colloidnav.common.wire.metrics_certs import SERVER_NAME, server_context

BUILD_INFO = "colloidnav_build_info"
TLS_TIMEOUT_S = 10.0
"""How long a TLS connection may take per step (handshake, request, reply) before it is
dropped: a client that connects and sends nothing holds one thread that long, no more."""


def package_version() -> str:
    """The installed colloidnav version ("unknown" in a source tree never installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("colloidnav")
    except PackageNotFoundError:
        return "unknown"


def register_service_metrics(registry: CollectorRegistry) -> Gauge:
    """Add `colloidnav_build_info` (value 1; labels: the package version and the wire
    protocol version) and the process collector (CPU, memory, file descriptors, start time)
    to a service's registry; return the build_info gauge."""
    from colloidnav.common.wire.protocol import PROTOCOL_VERSION

    info = Gauge(
        BUILD_INFO,
        "Always 1; the labels name the colloidnav version and the wire protocol version",
        ["version", "protocol"],
        registry=registry,
    )
    info.labels(version=package_version(), protocol=str(PROTOCOL_VERSION)).set(1)
    ProcessCollector(registry=registry)
    return info


def endpoint_tls(args: Any) -> ssl.SSLContext | None:
    """A service's metrics endpoint: HTTPS with client certificates required, from the
    certificates in its `--metrics-tls` folder, or plain HTTP (None); UsageError where the
    files are unusable. Services call it before their slow start-up work."""
    folder = getattr(args, "metrics_tls", None)
    if folder is None or getattr(args, "metrics_port", 0) < 0:
        return None
    return server_context(Path(folder))


class _QuietHandler(WSGIRequestHandler):
    def log_message(self, format: str, *args: Any) -> None:
        """No line per scrape."""


class _TLSServer(ThreadingWSGIServer):
    """The WSGI server of an HTTPS endpoint. The TLS handshake happens in each connection's
    own thread, under a timeout, not in the accepting one: a client that never completes it
    (plain HTTP, no certificate, a silent connection) holds up no other scrape."""

    context: ssl.SSLContext

    def finish_request(self, request: Any, client_address: Any) -> None:
        request.settimeout(TLS_TIMEOUT_S)
        try:
            conn = self.context.wrap_socket(request, server_side=True)
        except OSError:  # no client certificate, an unknown one, plain HTTP, a timeout
            return
        try:
            super().finish_request(conn, client_address)
        finally:
            conn.close()

    def handle_error(self, request: Any, client_address: Any) -> None:
        """A client gone mid-reply is not the endpoint's error."""


def _serve_tls(port: int, addr: str, registry: CollectorRegistry,
               context: ssl.SSLContext) -> _TLSServer:
    family = socket.getaddrinfo(addr, port, type=socket.SOCK_STREAM,
                                flags=socket.AI_PASSIVE)[0][0]
    server_class: type[_TLSServer] = type(
        "TLSServer", (_TLSServer,), {"address_family": family, "context": context})
    httpd = make_server(addr, port, make_wsgi_app(registry), server_class,
                        handler_class=_QuietHandler)
    threading.Thread(target=httpd.serve_forever, name="metrics-tls", daemon=True).start()
    return httpd


def serve_metrics(
    port: int, registry: CollectorRegistry | None = None, addr: str = "0.0.0.0",
    tls: ssl.SSLContext | None = None,
) -> int:
    """Start the /metrics server in a daemon thread; return the bound port.

    Port 0 asks the OS for a free port (many actors on one box); the bound port is returned
    so the service can log it and the launcher can list it for Prometheus. `tls` (a
    metrics_certs.server_context, as `endpoint_tls` makes it) makes it HTTPS.
    """
    served = REGISTRY if registry is None else registry
    if tls is not None:
        return int(_serve_tls(port, addr, served, tls).server_port)
    server, _thread = start_http_server(port, addr=addr, registry=served)
    return int(server.server_port)


class _TLSConnection(http.client.HTTPConnection):
    """HTTPS whose endpoint is checked under SERVER_NAME, whatever address is dialled."""

    def __init__(self, host: str, port: int | None, timeout: float,
                 context: ssl.SSLContext) -> None:
        super().__init__(host, port, timeout=timeout)
        self.context = context

    def connect(self) -> None:
        super().connect()
        self.sock = self.context.wrap_socket(self.sock, server_hostname=SERVER_NAME)


def _read_tls(url: str, timeout: float, context: ssl.SSLContext) -> str:
    parts = urllib.parse.urlsplit(url)
    conn = _TLSConnection(parts.hostname or "127.0.0.1", parts.port, timeout, context)
    try:
        conn.request("GET", parts.path or "/metrics")
        response = conn.getresponse()
        if response.status != 200:
            raise OSError(f"{url}: HTTP {response.status}")
        return response.read().decode()
    except http.client.HTTPException as exc:  # a torn reply: as unreadable as a refusal
        raise OSError(f"{url}: {exc!r}") from None
    finally:
        conn.close()


def scrape(
    url: str, timeout: float = 2.0, tls: ssl.SSLContext | None = None
) -> dict[str, list[tuple[dict[str, str], float]]]:
    """Read a /metrics endpoint: sample name -> [(labels, value), ...]; with `tls` (a
    metrics_certs.client_context) over HTTPS with the client certificate, whatever the URL's
    scheme. OSError where it cannot be read.

    Used by the launcher's progress line and by tests, exactly as Prometheus would read it.
    """
    import urllib.request

    from prometheus_client.parser import text_string_to_metric_families

    if tls is not None:
        text = _read_tls(url, timeout, tls)
    else:
        with urllib.request.urlopen(url, timeout=timeout) as response:
            text = response.read().decode()
    out: dict[str, list[tuple[dict[str, str], float]]] = {}
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            out.setdefault(sample.name, []).append((dict(sample.labels), float(sample.value)))
    return out


def total(samples: dict[str, list[tuple[dict[str, str], float]]], name: str) -> float:
    """Sum of a metric over all its label sets (0 when absent)."""
    return float(sum(v for _, v in samples.get(name, [])))
