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


def scrape(url: str, timeout: float = 2.0) -> dict[str, list[tuple[dict[str, str], float]]]:
    """Read a /metrics endpoint: sample name -> [(labels, value), ...].

    Used by the launcher's progress line and by tests, exactly as Prometheus would read it.
    """
    import urllib.request

    from prometheus_client.parser import text_string_to_metric_families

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
