"""Faults that only a process itself can suffer, for the processes of a `colloidnav bench
chaos` run (imported at start-up because the benchmark puts this folder first on their
PYTHONPATH; inert without COLLOIDNAV_CHAOS_DIR).

The benchmark asks for a fault with a file in COLLOIDNAV_CHAOS_DIR naming a role:
- `fsync-fail.<role>`: while it exists, os.fsync and os.fdatasync raise EIO in that role's
  processes, as they do when a disk fails its writeback;
- `kill-thread.<role>.<thread>`: the role's thread of that name is ended by an exception
  raised in it (as an unexpected error would end it); the file is removed once done.

A sitecustomize of the interpreter's own would be shadowed by this one in those processes;
this one looks for it and runs it too.
"""

from __future__ import annotations

import ctypes
import errno
import importlib.machinery
import importlib.util
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

POLL_S = 0.2


def role_of(argv: list[str]) -> str:
    """`colloidnav ROLE ...` or `python -m colloidnav ROLE ...` -> ROLE ('' otherwise)."""
    for i, arg in enumerate(argv[:-1]):
        if arg == "colloidnav" or arg.endswith("/colloidnav"):
            return argv[i + 1]
    return ""


def raise_in(thread: threading.Thread) -> bool:
    """Raise SystemExit inside `thread` at its next Python instruction; whether it ran."""
    if thread.ident is None or not thread.is_alive():
        return False
    done = ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(thread.ident),
                                                      ctypes.py_object(SystemExit))
    return bool(done == 1)


def kill_thread(name: str) -> bool:
    """End the running threads called `name` that way; whether there was one."""
    return any([raise_in(t) for t in threading.enumerate() if t.name == name])


def failing(real: Callable[[Any], None], flag: Path) -> Callable[[Any], None]:
    """`real` (os.fsync or os.fdatasync), raising EIO instead while `flag` exists."""

    def sync(fd: Any) -> None:
        if flag.exists():
            raise OSError(errno.EIO, "Input/output error (injected by bench chaos)")
        real(fd)

    return sync


def install(folder: Path, role: str) -> None:
    flag = folder / f"fsync-fail.{role}"
    os.fsync = failing(os.fsync, flag)  # type: ignore[assignment]
    os.fdatasync = failing(os.fdatasync, flag)  # type: ignore[assignment]

    def watch() -> None:
        prefix = f"kill-thread.{role}."
        while True:
            for request in folder.glob(prefix + "*"):
                if kill_thread(request.name[len(prefix):]):
                    request.unlink(missing_ok=True)
            time.sleep(POLL_S)

    threading.Thread(target=watch, name="chaos-agent", daemon=True).start()


def _run_shadowed() -> None:
    """Run the sitecustomize this one hides, if the interpreter has one."""
    here = str(Path(__file__).resolve().parent)
    rest = [p for p in sys.path if str(Path(p or ".").resolve()) != here]
    spec = importlib.machinery.PathFinder.find_spec("sitecustomize", rest)
    if spec is not None and spec.loader is not None:
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)


_folder = os.environ.get("COLLOIDNAV_CHAOS_DIR")
if _folder and __name__ == "sitecustomize":
    install(Path(_folder), role_of(list(getattr(sys, "orig_argv", sys.argv))))
    _run_shadowed()
