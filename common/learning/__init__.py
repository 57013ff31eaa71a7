"""The learning rule in one package: Double DQN from hindsight-relabelled n-step returns, with
DQfD's large-margin loss on teacher-labelled transitions. It imports neither ZeroMQ nor the
services; the replay and the learner services call it.

- `returns`: which goal each sampled transition learns for (HER's "future" goals) and its
  n-step return, as array functions over the replay's stored rows;
- `targets`: the Double-DQN target y = R + gamma^n (1 - terminated) Q_target(s_n, a*);
- `losses`: the large-margin loss J_E on teacher-labelled transitions;
- `dqn`: the networks, the optimiser and `DoubleDQN.update(batch)`, one gradient step;
- `settings`: the [replay] settings of the sampling (`SamplingConfig.from_config`);
- `build_learner(config)`: the learner a run's config describes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from colloidnav.common.learning.settings import SamplingConfig

if TYPE_CHECKING:
    from colloidnav.common.config import Config
    from colloidnav.common.learning.dqn import DoubleDQN

__all__ = ["SamplingConfig", "build_learner"]


def build_learner(config: Config, device: str | None = None) -> DoubleDQN:
    """The learner of a run's config: its [learner] settings (`device` overrides
    learner.device), the sensor width of [env], and the largest step count a batch may
    hold, [replay]'s n_step."""
    import dataclasses

    from colloidnav.common.learning.dqn import DoubleDQN  # torch, loaded on first use

    learner = dataclasses.replace(config.learner, device=device or config.learner.device)
    return DoubleDQN(config=learner, sensor_width=config.env.sensor_width,
                     max_n_steps=config.replay.n_step)
