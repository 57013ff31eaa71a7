"""The training curve: greedy success per evaluation map against wall time, from a run's
eval.jsonl (one JSON object a line, written by the evaluator)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from colloidnav.common import runfolder
from colloidnav.services.report.context import Context, new_figure


def read_eval_log(path: Path) -> list[dict[str, Any]]:
    """The records of an eval.jsonl; damaged lines (a run killed mid-write) are skipped."""
    return runfolder.read_eval_log(path)


def _num(value: Any) -> float:
    """A plottable number: null (no successes yet) becomes a gap."""
    return float("nan") if value is None else float(value)


def build(ctx: Context, run_dir: Path) -> dict[str, Any]:
    path = run_dir / "eval.jsonl"
    if not path.is_file():
        return {"skipped": f"no {path}"}
    records = read_eval_log(path)
    if not records:
        return {"skipped": f"no evaluation records in {path}"}
    maps = sorted({name for r in records for name in r["results"]})
    fig, (ax_s, ax_t) = new_figure(1, 2, figsize=(12, 4.5))
    final: dict[str, Any] = {}
    longest = max(float(r.get("time_s") or 0.0) for r in records)
    unit, per = ("h", 3600.0) if longest > 7200 else ("min", 60.0)
    for name in maps:
        pts = [(float(r.get("time_s") or 0.0) / per, r["results"][name]) for r in records
               if name in r["results"]]
        when = [p[0] for p in pts]
        ax_s.plot(when, [_num(p[1].get("success_rate")) for p in pts], "o-", ms=3, label=name)
        ax_t.plot(when, [_num(p[1].get("mean_arrival_time")) for p in pts], "o-", ms=3,
                  label=name)
        final[name] = pts[-1][1].get("success_rate")
    ax_s.set_xlabel(f"training wall time ({unit})")
    ax_s.set_ylabel("greedy success rate")
    ax_s.set_ylim(-0.02, 1.02)
    ax_t.set_xlabel(f"training wall time ({unit})")
    ax_t.set_ylabel("mean arrival time of successes (tau)")
    for ax in (ax_s, ax_t):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    last = records[-1]
    counts = [f"{last[k]} {k.replace('_', ' ')}" for k in ("env_steps", "updates")
              if isinstance(last.get(k), int) and last[k] >= 0]  # -1: not known to the log
    fig.suptitle(f"Training curve: {len(records)} greedy evaluations"
                 + (f", the last at {', '.join(counts)}" if counts else ""), fontsize=11)
    ctx.save(fig, "fig_training.png")
    return {"evaluations": len(records), "final_success_rate": final,
            "env_steps": last.get("env_steps"), "updates": last.get("updates"),
            "time_s": last.get("time_s")}
