"""`colloidnav export`: the ONNX and TorchScript files act as the checkpoint does, their
sidecar says what they read, and the shipped policy drives an environment from the file
alone (the loop of docs/deploy-policy.md)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

import colloidnav
from colloidnav.common.agent.policy import QNetworkPolicy, load_policy
from colloidnav.common.config import RETIRED_AT
from colloidnav.common.sim.envs import ColloidNavEnv
from colloidnav.services.bench.imitation import save_policy

from conftest import cli

ROOT = Path(__file__).resolve().parents[1]


def recorded_observations(n: int = 1000, seed: int = 0) -> dict[str, np.ndarray]:
    """n observations met along episodes on Moon (seen proxy), half the steps ON."""
    env = ColloidNavEnv("Moon", proxy="seen")
    rng = np.random.default_rng(seed)
    images, goals = [], []
    obs, _ = env.reset(seed=seed)
    while len(images) < n:
        images.append(obs["image"])
        goals.append(obs["goal_offset"])
        obs, _, terminated, truncated, _ = env.step(int(rng.random() < 0.5))
        if terminated or truncated or rng.random() < 0.01:
            obs, _ = env.reset(seed=int(rng.integers(1 << 30)))
    return {"image": np.stack(images), "goal_offset": np.stack(goals)}


@pytest.fixture(scope="module")
def observations() -> dict[str, np.ndarray]:
    return recorded_observations()


@pytest.mark.parametrize("arch", ["goal-overlay", "paper"])
def test_both_formats_act_as_the_checkpoint(tmp_path: Path, arch: str,
                                            observations: dict[str, np.ndarray]) -> None:
    save_policy(QNetworkPolicy.untrained(arch, seed=3, proxy="seen"),
                tmp_path / "checkpoints" / "ckpt-0000000007.pt", 7)
    policy = load_policy(tmp_path)
    expected = policy.q(observations)
    image, goal = observations["image"], observations["goal_offset"]
    for fmt, out in (("onnx", tmp_path / "p.onnx"), ("torchscript", tmp_path / "p.pt")):
        done = cli("export", str(tmp_path), "--format", fmt, "--out", str(out))
        assert done.returncode == 0, done.stderr
        if fmt == "onnx":
            session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
            (q,) = session.run(["q"], {"image": image, "goal": goal})
        else:
            net = torch.jit.load(str(out))
            q = net(torch.from_numpy(image), torch.from_numpy(goal)).detach().numpy()
        assert np.abs(q - expected).max() < 1e-4, fmt
        assert np.array_equal(q.argmax(1), expected.argmax(1)), fmt
        spec = json.loads(out.with_name(out.name + ".json").read_text())
        assert spec["format"] == fmt and spec["file"] == out.name
        assert spec["inputs"]["image"]["shape"] == ["batch", 30, 30]
        assert spec["proxy"] == {**spec["proxy"], "mode": "seen", "radius_a": 30.0}
        assert spec["control_step_tau"] == 0.1
        assert spec["source"]["updates"] == 7 and spec["source"]["network"] == arch


def checkpoint_naming(network: str, folder: Path) -> Path:
    """A checkpoint whose config names `network`, as a run from before 0.4.0 recorded it."""
    path = folder / "ckpt-0000000001.pt"
    save_policy(QNetworkPolicy.untrained("goal-overlay", seed=0), path, 1)
    payload = torch.load(path, weights_only=True)
    payload["learner"]["config"]["network"] = network
    torch.save(payload, path)
    return path


def test_a_checkpoint_under_the_networks_earlier_name_loads(tmp_path: Path) -> None:
    assert load_policy(checkpoint_naming("fast-ray", tmp_path)).arch == "goal-overlay"


def test_a_retired_network_and_a_bad_provenance_are_refused_in_one_line(tmp_path: Path) -> None:
    checkpoint_naming("fast-ray-memory", tmp_path)
    done = cli("export", str(tmp_path), "--out", str(tmp_path / "m.onnx"))
    assert done.returncode == 2 and "fast-ray-memory" in done.stderr
    assert RETIRED_AT in done.stderr and len(done.stderr.strip().splitlines()) == 1
    (tmp_path / "prov.json").write_text("[1, 2]")
    done = cli("export", str(tmp_path), "--out", str(tmp_path / "m.onnx"),
               "--provenance", str(tmp_path / "prov.json"))
    assert done.returncode == 2 and "JSON object" in done.stderr


def test_the_shipped_policy_is_small_and_says_where_it_came_from() -> None:
    path = colloidnav.DEFAULT_POLICY
    assert path.stat().st_size < 1_000_000
    spec = json.loads(path.with_suffix(".onnx.json").read_text())
    assert spec["file"] == path.name and spec["proxy"]["mode"] == "seen"
    assert spec["source"]["config"]["env"]["proxy"] == "seen"
    provenance = spec["provenance"]
    assert "commit" in provenance["trained_on"] and "colloidnav train" in provenance["trained_by"]
    assert min(provenance["success_rate_300_tasks"].values()) >= 0.9
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["image", "goal"]


def test_the_documented_loop_reaches_the_target_from_the_onnx_file_alone(
        tmp_path: Path) -> None:
    text = (ROOT / "docs" / "deploy-policy.md").read_text()
    (code,) = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(code.strip().splitlines()) <= 24
    script = tmp_path / "loop.py"
    script.write_text(code + "import sys as _s\nassert 'torch' not in _s.modules\n")
    done = subprocess.run([sys.executable, str(script), "FreeSpace"], capture_output=True,
                          text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    arrived = int(re.search(r"arrived in (\d+) of 100", done.stdout).group(1))
    assert arrived >= 95
