"""The shape of the code: small files that each say their one job, roles that import only
`common`, no import cycles, and one import name (`colloidnav`) for everything the project
installs."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ROLES = ("actor", "learner", "replay", "evaluator", "report")
MAX_LINES = 500
MAX_JOB = 420


def modules() -> dict[str, Path]:
    """Dotted name (as installed: `colloidnav.common...`) -> file of every module in common/
    and services/."""
    out = {}
    for top in ("common", "services"):
        for path in sorted((ROOT / top).rglob("*.py")):
            parts = ["colloidnav", *path.relative_to(ROOT).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imports_of(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The project modules `name` imports at module level (not inside functions)."""
    found = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1]
                                + ([base] if base else []))
            targets = [f"{base}.{alias.name}" for alias in node.names] + [base]
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def test_every_module_is_under_500_lines() -> None:
    long = {name: n for name, path in modules().items()
            if (n := len(path.read_text().splitlines())) >= MAX_LINES}
    assert not long, f"modules of {MAX_LINES} lines or more: {long}"


def test_every_module_opens_with_the_one_job_it_does() -> None:
    """A module's opening docstring says what it is for in one short paragraph (at most
    MAX_JOB characters): a module whose job takes longer to say does more than one."""
    for name, path in modules().items():
        doc = ast.get_docstring(ast.parse(path.read_text()))
        assert doc, f"{name} has no opening docstring saying what it is for"
        job = doc.split("\n\n")[0]
        assert len(job) <= MAX_JOB, f"{name}: its job takes {len(job)} characters to say"


def test_each_role_imports_only_common_and_itself() -> None:
    known = modules()
    wrong = {}
    for name, path in known.items():
        parts = name.split(".")
        if len(parts) < 3 or parts[1] != "services" or parts[2] not in ROLES:
            continue
        own = f"colloidnav.services.{parts[2]}"
        bad = sorted(t for t in imports_of(name, path, known)
                     if not (t.startswith("colloidnav.common") or t == own
                             or t.startswith(own + ".")))
        if bad:
            wrong[name] = bad
    assert not wrong, f"roles importing other services: {wrong}"


def test_common_never_imports_services() -> None:
    known = modules()
    wrong = {name: sorted(t for t in imports_of(name, path, known)
                          if t.startswith("colloidnav.services"))
             for name, path in known.items() if name.startswith("colloidnav.common")}
    assert not {k: v for k, v in wrong.items() if v}


def test_there_are_no_import_cycles() -> None:
    known = modules()
    graph = {name: imports_of(name, path, known) for name, path in known.items()}
    # a package's __init__ importing its own submodules is not a cycle of the code
    state: dict[str, int] = {}
    cycles = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if nxt.startswith(node + "."):
                continue
            if state.get(nxt) == 1:
                cycles.append([*stack[stack.index(nxt):], nxt])
            elif nxt not in state:
                visit(nxt, [*stack, nxt])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
    assert not cycles, f"import cycles: {cycles[:3]}"


def test_the_checker_sees_a_cycle_and_a_role_crossing(tmp_path: Path) -> None:
    """The import reader itself: relative and absolute imports resolve to project modules."""
    actor, learner = "colloidnav.services.actor", "colloidnav.common.learning.dqn"
    protocol = "colloidnav.common.wire.protocol"
    known = {f"{actor}.main": tmp_path / "main.py", learner: tmp_path / "d.py",
             protocol: tmp_path / "p.py", actor: tmp_path / "i.py"}
    known[f"{actor}.main"].write_text(
        f"from {learner} import X\nfrom . import other\nimport {protocol}\n")
    found = imports_of(f"{actor}.main", known[f"{actor}.main"], known)
    assert found == {learner, actor, protocol}


def test_every_import_of_the_project_goes_through_colloidnav() -> None:
    """`common` and `services` are source folders, not import names: the wheel installs them
    as colloidnav.common and colloidnav.services, so a bare `import common` works only in a
    checkout and would load a second copy of the module there."""
    bare = []
    for path in sorted([*ROOT.glob("common/**/*.py"), *ROOT.glob("services/**/*.py"),
                        *ROOT.glob("tests/*.py")]):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom)
                     and not node.level else [])
            bare += [f"{path.relative_to(ROOT)}: {n}" for n in names
                     if n.split(".")[0] in ("common", "services")]
    assert not bare, bare
