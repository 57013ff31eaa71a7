"""Prometheus helpers: every service serves its own /metrics on its own port."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, start_http_server


def serve_metrics(
    port: int, registry: CollectorRegistry | None = None, addr: str = "0.0.0.0"
) -> int:
    """Start the /metrics HTTP server in a daemon thread; return the bound port.

    Port 0 asks the OS for a free port (many actors on one box); the bound port is returned
    so the service can log it and the launcher can list it for Prometheus.
    """
    kwargs = {} if registry is None else {"registry": registry}
    server, _thread = start_http_server(port, addr=addr, **kwargs)
    return int(server.server_port)
