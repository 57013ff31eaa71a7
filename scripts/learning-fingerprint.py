"""Fingerprint of the learning rule: the same hand-made episodes, seeds and settings always
give the same batches and update results, so a change that should not alter learning can
be checked bit for bit against an earlier commit.

    python scripts/learning-fingerprint.py            # prints one JSON object of SHA-256s

It fills a replay buffer with 40 episodes (random walks towards a goal, some arriving, with
teacher labels and planned proxies), samples 30 batches of 128 with the default [replay]
settings (prioritised, HER, 3-step returns), passes each through the wire (encode, decode)
as the learner receives it, runs the default learner's update on it and sends the
priorities back. It hashes every batch field and every update's loss, Q and priorities,
and the final weights.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import torch

from colloidnav.common.config import Config
from colloidnav.common.wire.batches import BATCH, PackedBatch
from colloidnav.common.wire.protocol import NO_LABEL, make_chunk
from colloidnav.services.replay.buffer import ReplayBuffer

try:  # the learning package
    from colloidnav.common.learning import SamplingConfig, build_learner
except ImportError:  # commits before it (474d3cd and earlier): the services' own classes
    from colloidnav.services.learner.dqn import DoubleDQN  # type: ignore[import-not-found]
    from colloidnav.services.replay.buffer import SamplingConfig  # type: ignore[attr-defined]

    def build_learner(config: Config) -> DoubleDQN:  # type: ignore[misc]
        return DoubleDQN(config=config.learner, sensor_width=config.env.sensor_width,
                         max_n_steps=config.replay.n_step)


def build_replay_buffer(config: Config, seed: int) -> ReplayBuffer:
    return ReplayBuffer(config.replay.capacity, width=config.env.sensor_width,
                        sampling=SamplingConfig.from_config(config), seed=seed)


def episodes(rng: np.random.Generator, count: int, width: int) -> list:
    chunks, next_id = [], 1
    for episode in range(count):
        n = int(rng.integers(20, 120))
        goal = rng.uniform(20, 80, 2)
        xy = rng.uniform(0, 100, 2) + np.cumsum(rng.normal(0, 1.0, (n + 1, 2)), axis=0)
        arrives = episode % 3 == 0
        if arrives:  # the last step ends on the goal
            xy[-1] = goal
        theta = rng.uniform(-np.pi, np.pi, n + 1)
        pose = np.c_[xy, theta]
        terminated = np.zeros(n, bool)
        terminated[-1] = arrives
        labels = rng.integers(0, 2, n)
        labels[rng.random(n) < 0.3] = NO_LABEL
        proxy = xy[:-1] + rng.normal(0, 3.0, (n, 2))
        chunks.append(make_chunk(
            ids=np.arange(next_id, next_id + n), actor_id=1, episode_id=episode + 1,
            step=np.arange(n), weights_version=1,
            image=rng.random((n, width, width)) < 0.2,
            next_image=rng.random((n, width, width)) < 0.2,
            pose=pose[:-1], next_pose=pose[1:], goal=np.tile(goal, (n, 1)),
            action=rng.integers(0, 2, n), reward=terminated.astype(np.float32),
            terminated=terminated, truncated=np.zeros(n, bool), teacher_action=labels,
            proxy=proxy, next_proxy=proxy + rng.normal(0, 1.0, (n, 2)), width=width,
        ))
        next_id += n
    return chunks


def digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def main() -> None:
    config = Config()
    width = config.env.sensor_width
    torch.manual_seed(0)
    buffer = build_replay_buffer(config, seed=7)
    for chunk in episodes(np.random.default_rng(3), 40, width):
        buffer.insert(chunk)
    learner = build_learner(config)
    batches: dict[str, list[str]] = {}
    updates: list[str] = []
    for _ in range(30):
        arrays = buffer.sample(config.learner.batch_size)
        raw = BATCH.encode(PackedBatch(arrays, width))
        batch = BATCH.decode(raw, "batch", {}, width)
        for name in raw["fields"]:
            batches.setdefault(name, []).append(digest(getattr(batch, name)))
        out = learner.update(batch)
        updates.append(digest(np.float64([out["loss"], out["mean_q"], out["grad_norm"]]),
                              out["td_errors"]))
        buffer.update_priorities(batch.ids, out["td_errors"])
    weights = [v.detach().numpy() for v in learner.online.state_dict().values()]
    report = {
        "batches": {name: digest(np.array(v)) for name, v in sorted(batches.items())},
        "updates": digest(np.array(updates)),
        "weights": digest(*weights),
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
