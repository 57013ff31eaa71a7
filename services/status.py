"""`colloidnav status RUN [--json]`: how a run stands, from its folder alone.

Reads run.json (the launcher's pid and state), processes.json (each child's pid), the last
row of progress.csv (the counters), eval.jsonl (the last evaluation) and the checkpoints. A
running run shows which processes are alive; a finished one its last state. A launcher that
vanished without writing its end state (killed with SIGKILL, a machine that went down) shows
as `stopped`.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from colloidnav.common.cliutil import UsageError
from colloidnav.common.runfolder import (
    PROGRESS_FIELDS,
    SUCCESS_PREFIX,
    pid_alive,
    read_eval_log,
    read_json,
    read_progress,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", help="run folder (the one `colloidnav train` printed)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead")


def _int(value: Any) -> int | None:
    return None if value is None else int(value)


def run_status(run_dir: Path) -> dict[str, Any]:
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UsageError(f"no run folder {run_dir}")
    info = read_json(run_dir / "run.json")
    if not isinstance(info, dict):
        raise UsageError(f"{run_dir} is not a run folder (no run.json)")
    summary = read_json(run_dir / "summary.json")
    launcher_alive = pid_alive(info.get("launcher_pid"))
    state = info.get("state") or ("finished" if summary else "unknown")
    if state == "running" and not launcher_alive:
        state = "stopped"  # the launcher is gone without having written its end
    running = state == "running"

    processes = []
    for p in read_json(run_dir / "processes.json") or []:
        if not isinstance(p, dict):
            continue
        processes.append({
            "name": p.get("name"), "role": p.get("role"), "pid": p.get("pid"),
            "alive": running and pid_alive(p.get("pid")), "restarts": p.get("restarts", 0),
        })

    rows = read_progress(run_dir / "progress.csv")
    counters: dict[str, Any] | None = None
    if rows:
        last = rows[-1]
        counters = {k: last.get(k) for k in PROGRESS_FIELDS}
        for k in ("env_steps", "updates", "replay_size"):
            counters[k] = _int(counters[k])
        age = time.time() - (run_dir / "progress.csv").stat().st_mtime
        counters["written_s_ago"] = round(age, 1)
    elif isinstance(summary, dict):  # a run from before progress.csv
        counters = {"time_s": summary.get("wall_time_s"), "env_steps": _int(
            summary.get("env_steps")), "updates": _int(summary.get("updates"))}

    evals = read_eval_log(run_dir / "eval.jsonl")
    last_eval = None
    if evals:
        ev = evals[-1]
        last_eval = {
            "time_s": ev.get("time_s"), "env_steps": ev.get("env_steps"),
            "updates": ev.get("updates"), "weights_version": ev.get("weights_version"),
            "success_rate": {name: res.get("success_rate")
                             for name, res in ev["results"].items() if isinstance(res, dict)},
        }
    elif rows:  # the success columns of progress.csv, should eval.jsonl be gone
        rates = {k[len(SUCCESS_PREFIX):]: v for k, v in rows[-1].items()
                 if k.startswith(SUCCESS_PREFIX) and v is not None}
        last_eval = {"success_rate": rates} if rates else None

    checkpoints = sorted((run_dir / "checkpoints").glob("ckpt-*.pt"))
    return {
        "run_dir": str(run_dir.resolve()),
        "state": state,
        "launcher_pid": info.get("launcher_pid"),
        "launcher_alive": launcher_alive,
        "started": info.get("started"),
        "finished": info.get("finished"),
        "exit_code": info.get("exit_code"),
        "error": info.get("error"),
        "processes": processes,
        "counters": counters,
        "evaluations": len(evals),
        "last_evaluation": last_eval,
        "latest_checkpoint": str(checkpoints[-1]) if checkpoints else None,
        "join": info.get("join") if running else None,
    }


def _num(value: Any, spec: str = ",.0f") -> str:
    return "?" if value is None else format(value, spec)


def format_status(st: dict[str, Any]) -> str:
    lines = [f"run      {st['run_dir']}"]
    state = st["state"]
    if state == "running":
        state += f" (launcher pid {st['launcher_pid']}, since {st['started']})"
    elif st.get("finished"):
        state += f" at {st['finished']}, exit code {st['exit_code']}"
    lines.append(f"state    {state}")
    if st.get("error"):
        lines.append(f"error    {st['error']}")
    if st["processes"]:
        parts = []
        for p in st["processes"]:
            word = "up" if p["alive"] else "down"
            extra = f", {p['restarts']} restarts" if p["restarts"] else ""
            parts.append(f"{p['name']} {word}{extra}")
        lines.append("procs    " + "; ".join(parts))
    c = st["counters"]
    if c:
        line = (f"counters at {_num(c.get('time_s'))} s: env steps {_num(c.get('env_steps'))}"
                f" ({_num(c.get('env_steps_per_s'))}/s), updates {_num(c.get('updates'))}"
                f" ({_num(c.get('updates_per_s'), '.1f')}/s)")
        lines.append(line)
        lines.append(
            f"         loss {_num(c.get('loss'), '.4g')}, mean Q {_num(c.get('mean_q'), '.3f')},"
            f" epsilon {_num(c.get('epsilon'), '.3f')}, replay {_num(c.get('replay_size'))}"
        )
    else:
        lines.append("counters none yet")
    ev = st["last_evaluation"]
    if ev:
        rates = ", ".join(f"{k} {_num(v, '.0%')}" for k, v in ev["success_rate"].items())
        when = (f" at {_num(ev.get('time_s'))} s, version {ev.get('weights_version')}"
                if ev.get("time_s") is not None else "")
        lines.append(f"eval     {st['evaluations']} evaluations; the last{when}: {rates}")
    else:
        lines.append("eval     none yet")
    lines.append(f"ckpt     {st['latest_checkpoint'] or 'none yet'}")
    if st.get("join"):
        lines.append(f"join     {st['join']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    st = run_status(Path(args.run))
    print(json.dumps(st, indent=1) if args.json else format_status(st))
    return 0
