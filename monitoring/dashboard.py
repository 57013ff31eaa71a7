"""Generate the Grafana dashboard `grafana/dashboards/colloidnav.json` from one table.

Metric names live in `METRICS` and the panels in `PANELS`, so a renamed metric is a one-line
change here followed by `python monitoring/dashboard.py` (tests check the JSON is in sync, and
that `deploy/k8s/grafana/colloidnav.json` is the same file).

Every query is filtered by the dashboard's two template variables, `run` (the `run` label of
the scrape targets: the run folder's name for `colloidnav train`, the deployment's name under
compose, Swarm and Kubernetes) and `instance` (one scrape target); "All" is the regex `.*`.

`python monitoring/dashboard.py --queries` prints every panel's queries as Prometheus gets
them (variables set to "All", Grafana's interval variables to fixed durations), one
`title<TAB>query` a line; `--check URL` runs each against the Prometheus at URL (and the
variables' own queries), prints its result count and exits 1 when any returns no data
within `--wait` seconds (scripts/compose-smoke.sh and scripts/swarm-smoke.sh do this).
It needs only the standard library.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

OUTPUT = Path(__file__).parent / "grafana" / "dashboards" / "colloidnav.json"
DATASOURCE = {"type": "prometheus", "uid": "prometheus"}

# Prometheus names exported by the services (see `common/metrics.py` and services/*), and
# `up`, which Prometheus itself records for every target.
METRICS = {
    "up": "up",
    "start_time": "process_start_time_seconds",
    "build_info": "colloidnav_build_info",
    "env_steps": "colloidnav_actor_env_steps_total",
    "epsilon": "colloidnav_actor_epsilon",
    "policy_lag": "colloidnav_actor_policy_lag_seconds",
    "actor_version": "colloidnav_actor_weights_version",
    "learner_version": "colloidnav_learner_weights_version",
    "actor_weights_age": "colloidnav_actor_weights_age_seconds",
    "evaluator_weights_age": "colloidnav_evaluator_weights_age_seconds",
    "actor_refused": "colloidnav_actor_weights_refused_total",
    "evaluator_refused": "colloidnav_evaluator_weights_refused_total",
    "actor_reconnects": "colloidnav_actor_weights_reconnects_total",
    "evaluator_reconnects": "colloidnav_evaluator_weights_reconnects_total",
    "updates": "colloidnav_learner_updates_total",
    "learner_samples": "colloidnav_learner_samples_total",
    "loss": "colloidnav_learner_loss",
    "mean_q": "colloidnav_learner_mean_q",
    "margin_loss": "colloidnav_learner_margin_loss",
    "agreement": "colloidnav_learner_teacher_agreement_ratio",
    "success": "colloidnav_evaluator_success_ratio",
    "arrival": "colloidnav_evaluator_mean_arrival_time",
    "replay_size": "colloidnav_replay_size",
    "sampled": "colloidnav_replay_samples_total",
    "inserted": "colloidnav_replay_inserts_total",
    "rejected": "colloidnav_replay_rejected_messages_total",
}
RATE = "[$__rate_interval]"
SELECTOR = '{run=~"$run", instance=~"$instance"}'
ALL_VALUE = ".*"
"""What "All" stands for in a variable's regex match (it also matches an absent label)."""

# (name, label, query of its values)
VARIABLES: list[tuple[str, str, str]] = [
    ("run", "Run", f"label_values({METRICS['build_info']}, run)"),
    ("instance", "Instance", f'label_values({METRICS["build_info"]}{{run=~"$run"}}, instance)'),
]
# Fixed durations for Grafana's own interval variables outside Grafana (--queries).
INTERVALS = {"__rate_interval": "1m", "__interval": "15s", "__range": "1h"}


def m(key: str) -> str:
    """A metric selected by the dashboard's variables."""
    return METRICS[key] + SELECTOR


def rate(key: str, window: str = RATE) -> str:
    return f"rate({m(key)}{window})"


# (title, unit, [(PromQL, legend)], description)
PANELS: list[tuple[str, str, list[tuple[str, str]], str]] = [
    (
        "Targets up",
        "none",
        [(f"max by (job, instance) ({m('up')})", "{{job}} {{instance}}")],
        "1 while Prometheus scrapes the target, 0 while its scrapes fail.",
    ),
    (
        "Process restarts (past hour)",
        "none",
        [(f"sum by (job, instance) (changes({m('start_time')}[1h]))", "{{job}} {{instance}}")],
        "Times each target's process started anew within the past hour (its "
        "process_start_time_seconds changed): crashes restarted by the launcher, compose, "
        "Swarm or Kubernetes.",
    ),
    (
        "Environment steps / s",
        "ops",
        [
            (f"sum({rate('env_steps')})", "all actors"),
            (f"sum by (actor_id) ({rate('env_steps')})", "actor {{actor_id}}"),
        ],
        "Transitions collected per second, in total and per actor replica.",
    ),
    (
        "Learner updates / s",
        "ops",
        [(f"sum({rate('updates')})", "updates/s")],
        "Gradient steps per second.",
    ),
    (
        "Learner samples / s",
        "ops",
        [(f"sum({rate('learner_samples')})", "transitions/s")],
        "Transitions consumed by gradient updates per second (batch size x updates/s).",
    ),
    (
        "TD loss",
        "none",
        [(f"max({m('loss')})", "loss")],
        "Loss of the latest learner update.",
    ),
    (
        "Mean Q",
        "none",
        [(f"max({m('mean_q')})", "mean Q(s, a)")],
        "Mean Q(s, a) of the latest batch: a value that runs away signals divergence.",
    ),
    (
        "Exploration epsilon",
        "percentunit",
        [
            (f"avg({m('epsilon')})", "mean"),
            (f"max by (actor_id) ({m('epsilon')})", "actor {{actor_id}}"),
        ],
        "Mean exploration epsilon of each actor's particles.",
    ),
    (
        "Teacher margin loss",
        "none",
        [(f"max({m('margin_loss')})", "margin loss")],
        "Large-margin loss of the latest batch's teacher-labelled transitions (0 without "
        "labels).",
    ),
    (
        "Teacher agreement",
        "percentunit",
        [(f"max({m('agreement')})", "greedy = teacher")],
        "Share of the latest batch's labelled states whose greedy action is the teacher's.",
    ),
    (
        "Success ratio per map",
        "percentunit",
        [(f"max by (map) ({m('success')})", "{{map}}")],
        "Share of greedy evaluation episodes that reached the target, per evaluation map.",
    ),
    (
        "Mean arrival time per map (tau)",
        "none",
        [(f"max by (map) ({m('arrival')})", "{{map}}")],
        "Mean first-arrival time of the successful evaluation episodes, in tau (simulation "
        "time units, not seconds of wall time).",
    ),
    (
        "Policy lag",
        "s",
        [(f"max by (actor_id) ({m('policy_lag')})", "actor {{actor_id}}")],
        "Age of the weights each actor acts with, since the learner broadcast them.",
    ),
    (
        "Policy lag (versions behind)",
        "none",
        [
            (
                f"scalar(max({m('learner_version')})) - max by (actor_id) ({m('actor_version')})",
                "actor {{actor_id}}",
            )
        ],
        "Weight versions the learner has published since the one each actor acts with.",
    ),
    (
        "Weights age",
        "s",
        [
            (f"max by (actor_id) ({m('actor_weights_age')})", "actor {{actor_id}}"),
            (f"max({m('evaluator_weights_age')})", "evaluator"),
        ],
        "Seconds since the learner last confirmed, by weights or a heartbeat, that the weights "
        "acted on are its newest: it grows while the learner is stopped or the link is dead.",
    ),
    (
        "Weights refused and reconnects / s",
        "ops",
        [
            (f"sum({rate('actor_refused', '[5m]')})", "actors: refused"),
            (f"sum({rate('evaluator_refused', '[5m]')})", "evaluator: refused"),
            (f"sum({rate('actor_reconnects', '[5m]')})", "actors: reconnects"),
            (f"sum({rate('evaluator_reconnects', '[5m]')})", "evaluator: reconnects"),
        ],
        "Weights that did not fit the subscriber's network (another network or sensor width; "
        "it keeps acting on what it has), and reconnections after 3 heartbeat periods of "
        "silence from the learner.",
    ),
    (
        "Replay size",
        "short",
        [(f"max({m('replay_size')})", "transitions")],
        "Transitions held by the replay server.",
    ),
    (
        "Replay ratio (samples per insert)",
        "none",
        [(f"sum({rate('sampled')}) / sum({rate('inserted')})", "sampled / inserted")],
        "Transitions sampled for learning per transition inserted.",
    ),
    (
        "Rejected messages / s",
        "ops",
        [(f"sum by (reason) ({rate('rejected', '[5m]')})", "{{reason}}")],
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


def variable(name: str, label: str, query: str) -> dict:
    return {
        "name": name,
        "label": label,
        "type": "query",
        "datasource": DATASOURCE,
        "definition": query,
        "query": {"query": query, "refId": "StandardVariableQuery"},
        "refresh": 2,  # on every time range change: new runs and instances appear
        "includeAll": True,
        "multi": True,
        "allValue": ALL_VALUE,
        "current": {"selected": True, "text": ["All"], "value": ["$__all"]},
        "options": [],
        "regex": "",
        "sort": 1,
        "hide": 0,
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
        "templating": {"list": [variable(*v) for v in VARIABLES]},
        "panels": [panel(i, *p) for i, p in enumerate(PANELS)],
    }


def render() -> str:
    return json.dumps(dashboard(), indent=2) + "\n"


def substitute(expr: str, values: dict[str, str]) -> str:
    """`expr` with Grafana's `$name` / `${name}` replaced from `values` (others kept)."""
    return re.sub(r"\$\{(\w+)\}|\$(\w+)",
                  lambda g: values.get(g.group(1) or g.group(2), g.group(0)), expr)


def panel_queries(dash: dict, values: dict[str, str] | None = None) -> list[tuple[str, str]]:
    """(panel title, query) of every target of `dash`, its template variables set to their
    "All" value and Grafana's interval variables to `INTERVALS`, unless `values` says else."""
    settings = {v["name"]: v.get("allValue") or ALL_VALUE
                for v in dash.get("templating", {}).get("list", [])}
    settings.update(INTERVALS)
    settings.update(values or {})
    return [(p["title"], substitute(t["expr"], settings))
            for p in dash.get("panels", []) for t in p.get("targets", [])]


def prometheus_api(url: str, path: str, **params: str) -> object:
    """The `data` of a Prometheus HTTP API answer (raises on an error status)."""
    query = f"{url.rstrip('/')}{path}?{urllib.parse.urlencode(params)}"
    with urllib.request.urlopen(query, timeout=10) as resp:
        body = json.loads(resp.read())
    if body.get("status") != "success":
        raise RuntimeError(f"{path}: {body}")
    return body["data"]


def check(url: str, dash: dict, wait_s: float = 0.0, out=sys.stderr) -> list[str]:
    """Run every panel's query (variables at "All") and each variable's values query against
    the Prometheus at `url`, retrying those without data for up to `wait_s` seconds; print one
    line each with its result count; return what returned nothing."""
    queries = panel_queries(dash)
    results: dict[str, list] = {}
    end = time.monotonic() + wait_s
    while True:
        for _title, expr in queries:
            if not results.get(expr):
                results[expr] = prometheus_api(url, "/api/v1/query", query=expr)["result"]
        if all(results.values()) or time.monotonic() >= end:
            break
        time.sleep(min(5.0, max(0.0, end - time.monotonic())))
    empty = []
    for title, expr in queries:
        res = results[expr]
        first = res[0]["value"][1] if res else "-"
        print(f"dashboard-check: {len(res):3d} result(s), first {first}: {title}: {expr}",
              file=out)
        if not res:
            empty.append(f"{title}: {expr}")
    for v in dash.get("templating", {}).get("list", []):
        # label_values(METRIC, LABEL): the label API's values of LABEL among METRIC's series
        found = re.fullmatch(r"label_values\((.+),\s*(\w+)\)", v["definition"])
        if not found:
            continue
        selector = substitute(found.group(1), {x["name"]: ALL_VALUE
                                               for x in dash["templating"]["list"]})
        values = prometheus_api(url, f"/api/v1/label/{found.group(2)}/values",
                                **{"match[]": selector})
        print(f"dashboard-check: {len(values):3d} value(s) of ${v['name']}: {values}", file=out)
        if not values:
            empty.append(f"variable {v['name']}: {v['definition']}")
    for line in empty:
        print(f"dashboard-check: NO DATA: {line}", file=out)
    checked = len(queries) + len(dash.get("templating", {}).get("list", []))
    print(f"dashboard-check: {checked - len(empty)} of {checked} queries returned data "
          f"({len(queries)} panel queries, the variables' values)", file=out)
    return empty


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--queries", action="store_true",
                        help="print every panel's queries (title<TAB>query) of the JSON file")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="with --queries: a variable's value (default: All, i.e. .*)")
    parser.add_argument("--check", metavar="URL",
                        help="run every query against the Prometheus at URL; exit 1 if one "
                             "returns no data")
    parser.add_argument("--wait", type=float, default=0.0, metavar="S",
                        help="with --check: retry queries without data for up to S seconds")
    args = parser.parse_args(argv)
    if args.check:
        return 1 if check(args.check, json.loads(OUTPUT.read_text()), args.wait) else 0
    if args.queries:
        values = dict(item.split("=", 1) for item in args.set)
        for title, expr in panel_queries(json.loads(OUTPUT.read_text()), values):
            print(f"{title}\t{expr}")
        return 0
    OUTPUT.parent.mkdir(parents=True, exist_ok=True)
    OUTPUT.write_text(render())
    print(f"wrote {OUTPUT}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
