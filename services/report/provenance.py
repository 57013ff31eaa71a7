"""Where a scored agent came from, written without machine paths.

For each trained run a report scores, summary.json and report.md record:

- `run`: the run folder as given, relative to the working folder when it lies inside it
  (`runs/exp1`), else its name alone (`exp1`): never an absolute path;
- `checkpoint`: the checkpoint scored, relative to that run folder
  (`checkpoints/ckpt-0000090337.pt`);
- `commit`: the commit the run was trained on, where the run's files record one (a
  `commit` entry of the checkpoint or of run.json), else "unknown";
- `config`: the config file the run folder holds (`config.toml`), or None;
- `settings`: the checkpoint's config entries that differ from this code's defaults
  (`{"learner.seed": 1, "env.proxy": "straight"}`); entries the run's config does not
  record are not listed;
- `settings_not_in_this_code`: entries of the run's config that this code no longer has
  (their values as recorded; `common.config.RETIRED` values that mean "off" are left out).

The command line in the report is written the same way (`shown_path`, `shown_source`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

UNKNOWN_COMMIT = "unknown"


def shown_path(path: str | Path) -> str:
    """`path` relative to the working folder where it lies inside it, else its name."""
    given = Path(path)
    cwd = Path(os.getcwd())
    absolute = Path(os.path.abspath(given))
    for base, target in ((cwd, absolute), (cwd.resolve(), absolute.resolve())):
        try:
            relative = target.relative_to(base)
        except ValueError:
            continue
        if relative.parts:
            return relative.as_posix()
        break  # the working folder itself: its name
    return absolute.resolve().name or absolute.name or "."


def run_folder(checkpoint: str | Path) -> Path:
    """The run folder of a checkpoint file: the folder above `checkpoints/`, else the
    checkpoint's own folder (a bare checkpoint folder)."""
    folder = Path(checkpoint).parent
    return folder.parent if folder.name == "checkpoints" else folder


def relative_checkpoint(checkpoint: str | Path) -> str:
    """The checkpoint's path inside its run folder: 'checkpoints/ckpt-0000090337.pt'."""
    path = Path(checkpoint)
    return Path(os.path.relpath(os.path.abspath(path),
                                os.path.abspath(run_folder(path)))).as_posix()


def shown_source(source: str | Path) -> str:
    """A --run / --checkpoint / --baseline value for the recorded command line: a
    checkpoint file as its shown run folder and its path inside it, a folder as
    `shown_path` writes it."""
    path = Path(source)
    if path.is_file():
        return f"{shown_path(run_folder(path))}/{relative_checkpoint(path)}"
    return shown_path(path)


def recorded_commit(payload: dict[str, Any], run: Path) -> str:
    """The commit the run was trained on, as its checkpoint or run.json records it."""
    from colloidnav.common.runfolder import read_json

    for source in (payload, read_json(run / "run.json")):
        value = source.get("commit") if isinstance(source, dict) else None
        if isinstance(value, str) and value.strip():
            return value.strip()
    return UNKNOWN_COMMIT


def _no_machine_path(value: Any) -> Any:
    """A setting as recorded, an absolute path in it (a map file) written by `shown_path`."""
    if isinstance(value, list | tuple):
        return [_no_machine_path(v) for v in value]
    if isinstance(value, str) and os.path.isabs(value):
        return shown_path(value)
    return value


def _same(value: Any, default: Any) -> bool:
    if isinstance(default, list | tuple) and isinstance(value, list | tuple):
        return len(value) == len(default) and all(
            _same(v, d) for v, d in zip(value, default, strict=True))
    return bool(value == default)


def config_settings(config: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """(entries that differ from this code's defaults, entries this code does not have)
    of a checkpoint's config, each keyed 'section.key'."""
    from colloidnav.common.config import RETIRED, Config

    defaults = Config().to_dict()
    changed: dict[str, Any] = {}
    unknown: dict[str, Any] = {}
    if not isinstance(config, dict):
        return changed, unknown
    for section, values in config.items():
        if not isinstance(values, dict):
            continue
        known = defaults.get(section, {})
        for key, value in values.items():
            name = f"{section}.{key}"
            if key in known:
                if not _same(value, known[key]):
                    changed[name] = _no_machine_path(value)
            elif (section, key) in RETIRED:
                accepted = RETIRED[section, key]  # the accepted value, or (it, why)
                accepted = accepted[0] if isinstance(accepted, tuple) else accepted
                if accepted is not None and str(value) != str(accepted):
                    unknown[name] = _no_machine_path(value)
            else:
                unknown[name] = _no_machine_path(value)
    return changed, unknown


def provenance(checkpoint: str | Path, payload: dict[str, Any]) -> dict[str, Any]:
    """What summary.json records of one scored run (see the module's docstring)."""
    run = run_folder(checkpoint)
    settings, gone = config_settings(payload.get("config"))
    return {
        "run": shown_path(run),
        "checkpoint": relative_checkpoint(checkpoint),
        "commit": recorded_commit(payload, run),
        "config": "config.toml" if (run / "config.toml").is_file() else None,
        "settings": settings,
        "settings_not_in_this_code": gone,
    }


def describe(source: dict[str, Any]) -> str:
    """One line of report.md: run, checkpoint, commit, config and its non-default settings."""
    settings = source.get("settings") or {}
    gone = source.get("settings_not_in_this_code") or {}
    text = (f"run `{source['run']}`, checkpoint `{source['checkpoint']}`, trained on commit "
            f"`{source['commit']}`, config "
            + (f"`{source['config']}`" if source.get("config") else "not in the run folder")
            + "; settings other than this code's defaults: "
            + (", ".join(f"`{k}={_value(v)}`" for k, v in settings.items()) or "none"))
    if gone:
        text += "; settings this code no longer has: " + ", ".join(
            f"`{k}={_value(v)}`" for k, v in gone.items())
    return text


def _value(value: Any) -> str:
    if isinstance(value, list | tuple):
        return ",".join(_value(v) for v in value)
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)
