"""`colloidnav prometheus-config`: a ready Prometheus scrape configuration for local runs.

`colloidnav train` keeps RUN_DIR/prometheus/targets.json up to date (every process of the
run, and actors that joined later by hand); Prometheus re-reads it by itself (file_sd).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--targets",
        default="runs/*/prometheus/targets.json",
        help="file-SD targets file(s); globs allowed (default: every run under ./runs)",
    )
    parser.add_argument("--scrape-interval", default="5s", help="scrape interval")


def scrape_config(targets: str, interval: str) -> str:
    path = targets if "*" in targets else str(Path(targets).resolve())
    return f"""global:
  scrape_interval: {interval}
  evaluation_interval: {interval}

scrape_configs:
  - job_name: colloidnav
    file_sd_configs:
      - files: ["{path}"]
        refresh_interval: 5s
"""


def run(args: argparse.Namespace) -> int:
    print(scrape_config(args.targets, args.scrape_interval), end="")
    return 0
