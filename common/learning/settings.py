"""The learning settings the replay's sampling needs, taken from a run's config in one place.

The learner's own settings are `common.config.LearnerConfig` (the network, Adam, the
discount, the target network's averaging, the large-margin loss); `SamplingConfig` holds the
[replay] settings that shape each sample's goal and return, with the learner's discount.
"""

from __future__ import annotations

from dataclasses import dataclass

from colloidnav.common.config import Config, LearnerConfig, ReplayConfig

_REPLAY, _LEARNER = ReplayConfig(), LearnerConfig()


@dataclass(frozen=True)
class SamplingConfig:
    """How the replay samples: the [replay] settings of `common.config` (same names, same
    defaults) and the learner's discount; `from_config` takes them from a run's config."""

    prioritized: bool = _REPLAY.prioritized
    """Proportional prioritised sampling; False samples uniformly."""
    priority_exponent: float = _REPLAY.priority_exponent
    """alpha: P(i) ~ p_i^alpha."""
    importance_exponent: float = _REPLAY.importance_exponent
    """Importance-weight exponent: w_i = (N P(i))^-beta / max_j w_j."""
    her_k: float = _REPLAY.her_k
    """HER "future" ratio: a transition is relabelled with probability k / (k + 1)."""
    n_step: int = _REPLAY.n_step
    """Returns over up to n stored one-step transitions, built at sample time for the goal
    each sample ends up with (its own or a relabelled one)."""
    gamma: float = _LEARNER.gamma
    """Discount of the n-step returns (learner.gamma)."""

    def __post_init__(self) -> None:
        if not 1 <= self.n_step <= 255:  # n_steps travels as uint8
            raise ValueError(f"n_step must be in 1..255, not {self.n_step}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], not {self.gamma}")

    @classmethod
    def from_config(cls, config: Config) -> SamplingConfig:
        """The one mapping from a run's config to the replay's sampling."""
        r = config.replay
        return cls(prioritized=r.prioritized, priority_exponent=r.priority_exponent,
                   importance_exponent=r.importance_exponent, her_k=r.her_k,
                   n_step=r.n_step, gamma=config.learner.gamma)
