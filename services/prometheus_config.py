"""`colloidnav prometheus-config`: a ready Prometheus scrape configuration for local runs.

`colloidnav train` keeps RUN_DIR/prometheus/targets.json up to date (every process of the
run, and actors that joined later by hand); Prometheus re-reads it by itself (file_sd). With
`--metrics-tls DIR` (a key set's metrics/ folder), or a single run's targets file whose run
serves TLS, the job scrapes over HTTPS with the client certificate.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from colloidnav.common.wire.metrics_certs import CA, CLIENT_CERT, CLIENT_KEY, SERVER_NAME


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--targets",
        default="runs/*/prometheus/targets.json",
        help="file-SD targets file(s); globs allowed (default: every run under ./runs)",
    )
    parser.add_argument("--scrape-interval", default="5s", help="scrape interval")
    parser.add_argument(
        "--metrics-tls", type=Path, default=None, metavar="DIR",
        help="scrape over HTTPS with the client certificate in DIR (ca.crt, client.crt, "
        "client.key: a key set's metrics/ folder; default: the run's own, where --targets "
        "names one run whose endpoints serve TLS)",
    )


def run_tls(targets: str) -> Path | None:
    """The metrics/ folder of the run whose targets file `targets` is, where that run serves
    its metrics over TLS (its run.json says so); None for a glob or a plain run."""
    if "*" in targets:
        return None
    try:
        info = json.loads((Path(targets).resolve().parent.parent / "run.json").read_text())
    except (OSError, ValueError):
        return None
    folder = info.get("metrics_tls") if isinstance(info, dict) else None
    return Path(folder) if isinstance(folder, str) and folder else None


def tls_job(folder: Path) -> str:
    """The job's lines for HTTPS with the client certificate in `folder`."""
    folder = folder.resolve()
    return f"""    scheme: https
    tls_config:
      ca_file: "{folder / CA}"
      cert_file: "{folder / CLIENT_CERT}"
      key_file: "{folder / CLIENT_KEY}"
      server_name: {SERVER_NAME}
      insecure_skip_verify: false
"""


def scrape_config(targets: str, interval: str, tls: Path | None = None) -> str:
    """The configuration: one job reading `targets` (file_sd), over HTTPS with the client
    certificate in `tls` where given."""
    path = targets if "*" in targets else str(Path(targets).resolve())
    return f"""global:
  scrape_interval: {interval}
  evaluation_interval: {interval}

scrape_configs:
  - job_name: colloidnav
    file_sd_configs:
      - files: ["{path}"]
        refresh_interval: 5s
""" + (tls_job(tls) if tls is not None else "")


def run(args: argparse.Namespace) -> int:
    tls = args.metrics_tls or run_tls(args.targets)
    print(scrape_config(args.targets, args.scrape_interval, tls), end="")
    return 0
