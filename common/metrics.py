"""Prometheus helpers: every service serves its own /metrics on its own port.

Every service's registry also carries `colloidnav_build_info{version, protocol} 1` and the
standard `process_*` metrics (`process_start_time_seconds` tells restarts apart):
`register_service_metrics` adds both.
"""

from __future__ import annotations

from prometheus_client import (
    REGISTRY,
    CollectorRegistry,
    Gauge,
    ProcessCollector,
    start_http_server,
)

BUILD_INFO = "colloidnav_build_info"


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


def serve_metrics(
    port: int, registry: CollectorRegistry | None = None, addr: str = "0.0.0.0"
) -> int:
    """Start the /metrics HTTP server in a daemon thread; return the bound port.

    Port 0 asks the OS for a free port (many actors on one box); the bound port is returned
    so the service can log it and the launcher can list it for Prometheus.
    """
    served = REGISTRY if registry is None else registry
    server, _thread = start_http_server(port, addr=addr, registry=served)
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
