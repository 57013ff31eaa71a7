"""The wire and the replay server load neither torch nor gymnasium (checked in fresh
interpreters), and the environments still register whichever of colloidnav and
gymnasium is imported first."""

import json
import pkgutil
import subprocess
import sys

from colloidnav.common import sim, wire

HEAVY = ("torch", "gymnasium")


def heavy_modules_after_importing(modules: list[str]) -> dict[str, list[str]]:
    """module -> the HEAVY packages loaded once it (and those before it) were imported."""
    code = (
        "import importlib, json, sys\n"
        f"heavy, loaded = {HEAVY!r}, {{}}\n"
        f"for name in {modules!r}:\n"
        "    importlib.import_module(name)\n"
        "    loaded[name] = [h for h in heavy if h in sys.modules]\n"
        "print(json.dumps(loaded))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    return json.loads(out.stdout)


def test_no_module_of_the_wire_imports_torch_or_gymnasium() -> None:
    modules = [f"colloidnav.common.wire.{m.name}" for m in pkgutil.iter_modules(wire.__path__)]
    wanted = ("protocol", "messages", "replay_client")
    assert {f"colloidnav.common.wire.{m}" for m in wanted} <= set(modules)
    loaded = heavy_modules_after_importing(modules)
    assert loaded == {name: [] for name in modules}


def test_the_replay_server_imports_neither_torch_nor_gymnasium() -> None:
    assert heavy_modules_after_importing(["colloidnav.services.replay.main"]) == {
        "colloidnav.services.replay.main": []}


def test_the_environments_register_whichever_is_imported_first() -> None:
    for first, second in (("colloidnav", "gymnasium"), ("gymnasium", "colloidnav")):
        code = (f"import {first}, {second}, gymnasium\n"
                "print(sum(k.startswith('ColloidNav/') for k in gymnasium.registry))")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             check=True, timeout=120)
        assert int(out.stdout) == len(sim.ENV_MAP_NAMES) + 1, (first, second)  # Custom
