"""The build files a fresh machine uses: the Makefile's CPU torch wheel and its fallback, a
bare clone with no package host named in it, and docker-setup without a venv."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def make_dry_run(*args: str) -> str:
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    out = subprocess.run(["make", "-n", "-B", "venv", "VENV=/nonexistent/venv", *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=60, check=True)
    return out.stdout.replace("\\\n", " ")


def test_makefile_installs_the_cpu_torch_build_with_a_fallback() -> None:
    """`make venv` pulling the 2 GB CUDA torch, replacing pip's index, or torch installed late."""
    pin = re.search(r'"torch==([^"]+)"', (ROOT / "pyproject.toml").read_text()).group(1)
    lines = [" ".join(line.split()) for line in make_dry_run().splitlines()]
    (torch_line,) = [line for line in lines if f"install -q torch=={pin}" in line]
    first, fallback = torch_line.split(" || ")
    assert first.endswith("--extra-index-url https://download.pytorch.org/whl/cpu")
    assert fallback == f"/nonexistent/venv/bin/python -m pip install -q torch=={pin}"
    assert "--index-url" not in first.replace("--extra-index-url", "")  # never replaces pip's
    # The torch step comes before the project's own install, which would otherwise pull torch.
    project = next(i for i, line in enumerate(lines) if "-e '.[dev]'" in line)
    assert lines.index(torch_line) < project
    assert "--extra-index-url" not in make_dry_run("TORCH_INDEX=")


def test_makefile_falls_back_to_the_configured_indexes(tmp_path: Path) -> None:
    """`make venv` failing where PyTorch's CPU index is unreachable: it falls back to pip's."""
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    venv = tmp_path / "venv"
    (venv / "bin").mkdir(parents=True)
    log = tmp_path / "pip.log"
    fake = venv / "bin" / "python"
    fake.write_text(f'#!/bin/sh\necho "$*" >> {log}\n'
                    'case "$*" in *--extra-index-url*) exit 1;; esac\n')
    fake.chmod(0o755)
    subprocess.run(["make", "-B", "venv", f"VENV={venv}"], cwd=ROOT, capture_output=True,
                   text=True, timeout=60, check=True)
    calls = log.read_text().splitlines()
    torch = [c for c in calls if "torch==" in c]
    assert len(torch) == 2 and "--extra-index-url" in torch[0]
    assert "--extra-index-url" not in torch[1]
    assert (venv / ".installed").exists()


def tracked_text_files() -> dict[str, str]:
    try:
        names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                               text=True, timeout=60, check=True).stdout.split("\0")
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    texts = {}
    for name in filter(None, names):
        path = ROOT / name
        if path.is_file() and path.stat().st_size < 2_000_000:
            try:
                texts[name] = path.read_text()
            except UnicodeDecodeError:
                continue
    return texts


# Words that name package archives, indexes and their mirrors, as parts of a host name.
MIRROR_WORDS = ("pypi", "pythonhosted", "debian", "ubuntu", "npmjs", "yarnpkg", "mirror",
                "mirrors", "tuna", "aliyun", "ustc", "douban", "artifactory", "nexus", "devpi")
HOST = re.compile(r"\b(?:[a-z0-9-]+\.)+(?:org|com|net|io|cn|edu|dev|de|uk|jp)\b", re.I)
INFRA = ("Makefile", "Dockerfile", "docker-compose", ".env.example", "pyproject.toml",
         "scripts/", "deploy/", ".ci/", "monitoring/")
# Hosts the deployment files may name: PyTorch's own wheel index, and the services' names.
INFRA_URL_HOSTS = {"download.pytorch.org", "127.0.0.1", "localhost", "0.0.0.0", "prometheus",
                   "grafana", "replay", "learner", "HOST", "MANAGER"}


def test_no_package_mirror_host_is_named() -> None:
    """A mirror host baked into the files fails every install where that mirror is unreachable."""
    for name, text in tracked_text_files().items():
        for host in HOST.findall(text):
            parts = re.split(r"[.-]", host.lower())
            assert not set(parts) & set(MIRROR_WORDS), f"{name} names the host {host}"
        if name.startswith(INFRA):
            for host in re.findall(r"\b[a-z][a-z0-9+.-]*://([A-Za-z0-9_.-]+)", text):
                assert host in INFRA_URL_HOSTS, f"{name} names the host {host}"


def shell_function(script: str, name: str) -> str:
    text = (ROOT / script).read_text()
    match = re.search(rf"^{name}\(\) \{{\n.*?^\}}\n", text, re.M | re.S)
    assert match, f"{script} has no function {name}"
    return match.group(0)


def test_docker_setup_needs_no_venv(tmp_path: Path) -> None:
    """scripts/docker-setup.sh failing on a clone without .venv: it takes any python3 with pip."""
    if shutil.which("python3") is None or shutil.which("bash") is None:
        pytest.skip("needs bash and python3")
    func = shell_function("scripts/docker-setup.sh", "find_pip_python")
    run = subprocess.run(["bash", "-c", f"{func}\nfind_pip_python"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60, env={**os.environ, "PY": ""})
    has_pip = subprocess.run(["python3", "-m", "pip", "--version"], capture_output=True,
                             timeout=60).returncode == 0
    assert (run.stdout.strip(), run.returncode) == (("python3", 0) if has_pip else ("", 1))
    assert ".venv/bin" not in (ROOT / "scripts" / "compose-smoke.sh").read_text()
