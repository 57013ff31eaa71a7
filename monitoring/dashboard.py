"""Generate the Grafana dashboard `grafana/dashboards/colloidnav.json` from one table.

Metric names live in `METRICS` and the panels in `PANELS`, so a renamed metric is a one-line
change here followed by `python monitoring/dashboard.py` (tests check the JSON is in sync).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

OUTPUT = Path(__file__).parent / "grafana" / "dashboards" / "colloidnav.json"
DATASOURCE = {"type": "prometheus", "uid": "prometheus"}

# Prometheus names exported by the services (see `common/metrics.py` and services/*).
METRICS = {
    "env_steps": "colloidnav_actor_env_steps_total",
    "policy_lag": "colloidnav_actor_policy_lag_seconds",
    "actor_version": "colloidnav_actor_weights_version",
    "learner_version": "colloidnav_learner_weights_version",
    "updates": "colloidnav_learner_updates_total",
    "loss": "colloidnav_learner_loss",
    "success": "colloidnav_evaluator_success_rate",
    "replay_size": "colloidnav_replay_size",
    "sampled": "colloidnav_replay_samples_total",
    "inserted": "colloidnav_replay_inserts_total",
    "rejected": "colloidnav_replay_rejected_messages_total",
}
M = METRICS
RATE = "[1m]"

# (title, unit, [(PromQL, legend)], description)
PANELS: list[tuple[str, str, list[tuple[str, str]], str]] = [
    (
        "Environment steps / s",
        "ops",
        [
            (f"sum(rate({M['env_steps']}{RATE}))", "all actors"),
            (f"sum by (actor_id) (rate({M['env_steps']}{RATE}))", "actor {{actor_id}}"),
        ],
        "Transitions collected per second, in total and per actor replica.",
    ),
    (
        "Learner updates / s",
        "ops",
        [(f"sum(rate({M['updates']}{RATE}))", "updates/s")],
        "Gradient steps per second.",
    ),
    (
        "TD loss",
        "none",
        [(M["loss"], "loss")],
        "Loss of the latest learner update.",
    ),
    (
        "Success rate per map",
        "percentunit",
        [(f"max by (map) ({M['success']})", "{{map}}")],
        "Fraction of evaluation episodes that reached the target, per evaluation map.",
    ),
    (
        "Policy lag",
        "s",
        [(f"max by (actor_id) ({M['policy_lag']})", "actor {{actor_id}}")],
        "Age of the weights each actor acts with, since the learner broadcast them.",
    ),
    (
        "Policy lag (versions behind)",
        "none",
        [
            (
                f"scalar(max({M['learner_version']})) - max by (actor_id) ({M['actor_version']})",
                "actor {{actor_id}}",
            )
        ],
        "Weight versions the learner has published since the one each actor acts with.",
    ),
    (
        "Replay size",
        "short",
        [(f"max({M['replay_size']})", "transitions")],
        "Transitions held by the replay server.",
    ),
    (
        "Samples per insert",
        "none",
        [
            (
                f"sum(rate({M['sampled']}{RATE})) / sum(rate({M['inserted']}{RATE}))",
                "sampled / inserted",
            )
        ],
        "Replay ratio: transitions sampled for learning per transition inserted.",
    ),
    (
        "Rejected messages / s",
        "ops",
        [(f"sum by (reason) (rate({M['rejected']}[5m]))", "{{reason}}")],
        "Messages the replay server refused (malformed, too large, wrong version...).",
    ),
]


def panel(index: int, title: str, unit: str, queries: list[tuple[str, str]], desc: str) -> dict:
    width, height = 12, 8
    return {
        "id": index + 1,
        "type": "timeseries",
        "title": title,
        "description": desc,
        "datasource": DATASOURCE,
        "gridPos": {"x": (index % 2) * width, "y": (index // 2) * height, "w": width, "h": height},
        "fieldConfig": {"defaults": {"unit": unit}, "overrides": []},
        "options": {"legend": {"displayMode": "list", "placement": "bottom"}},
        "targets": [
            {"refId": chr(ord("A") + i), "datasource": DATASOURCE, "expr": expr,
             "legendFormat": legend}
            for i, (expr, legend) in enumerate(queries)
        ],
    }


def dashboard() -> dict:
    return {
        "uid": "colloidnav",
        "title": "colloidnav training",
        "tags": ["colloidnav"],
        "timezone": "browser",
        "schemaVersion": 39,
        "version": 1,
        "refresh": "10s",
        "time": {"from": "now-30m", "to": "now"},
        "panels": [panel(i, *p) for i, p in enumerate(PANELS)],
    }


def render() -> str:
    return json.dumps(dashboard(), indent=2) + "\n"


def main() -> int:
    OUTPUT.parent.mkdir(parents=True, exist_ok=True)
    OUTPUT.write_text(render())
    print(f"wrote {OUTPUT}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
