"""`colloidnav export RUN --format onnx|torchscript --out FILE`: a run's greedy policy as a
network file for other runtimes, and beside it FILE.json, the sidecar that says what the
network reads and returns (`colloidnav.common.agent.export`)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from colloidnav.common.agent.export import FORMATS, export_network, observation_spec
from colloidnav.common.agent.policy import find_checkpoint, load_checkpoint_payload, load_policy
from colloidnav.common.cliutil import UsageError
from colloidnav.common.config import EnvConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", help="a run folder, checkpoint folder or checkpoint file "
                                    "(a folder: its newest checkpoint)")
    parser.add_argument("--format", choices=FORMATS, default="onnx",
                        help="onnx (any ONNX runtime) or torchscript (torch.jit.load)")
    parser.add_argument("--out", type=Path, required=True,
                        help="the network file; the sidecar is written beside it as OUT.json")
    parser.add_argument("--provenance", type=Path, default=None,
                        help="a JSON object recorded in the sidecar as 'provenance' (for "
                             "example the commit that trained the run and its scores)")


def sidecar_path(out: Path) -> Path:
    return out.with_name(out.name + ".json")


def read_provenance(path: Path | None) -> dict[str, Any] | None:
    if path is None:
        return None
    try:
        value = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise UsageError(f"{path} is not JSON: {e}") from None
    if not isinstance(value, dict):
        raise UsageError(f"{path} must hold a JSON object")
    return value


def run(args: argparse.Namespace) -> int:
    provenance = read_provenance(args.provenance)
    checkpoint = find_checkpoint(args.run)
    try:
        policy = load_policy(checkpoint)
    except ValueError as e:  # not a checkpoint, or one of a network this version lacks
        raise UsageError(str(e)) from None
    payload = load_checkpoint_payload(checkpoint)
    config = payload.get("config") or {}
    env = config.setdefault("env", {})
    env["proxy"] = policy.proxy  # the planner's name as this version spells it
    out: Path = args.out
    try:
        export_network(policy.net, args.format, out)
    except ValueError as e:
        raise UsageError(str(e)) from None
    spec = observation_spec(policy.sensor_width, policy.proxy, str(env.get("physics", "default")),
                            int(env.get("max_episode_steps", EnvConfig().max_episode_steps)))
    learner = payload["learner"]
    spec["format"] = args.format
    spec["file"] = out.name
    spec["source"] = {
        "checkpoint": checkpoint.name,
        "network": policy.arch,
        "updates": int(learner.get("updates", -1)),
        "weights_version": policy.version,
        "config": config,
        "command": shlex.join(["colloidnav", *sys.argv[1:]]),
    }
    if provenance is not None:
        spec["provenance"] = provenance
    sidecar_path(out).write_text(json.dumps(spec, indent=2) + "\n")
    print(f"wrote {out} ({out.stat().st_size / 1024:.0f} KiB, {args.format}) and "
          f"{sidecar_path(out)}")
    return 0
