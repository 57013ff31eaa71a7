"""The sampling side of the learning rule, as array functions: which goal each sample learns
for (hindsight relabelling), and the return side of its Bellman target (n-step returns).

The replay stores one-step transitions as actors send them, in arrays indexed by slot
(`rows`: field name -> array), and an index of each episode's slots in arrival order
(`EpisodeSlots`). For a batch of sampled slots these functions give the goal each sample
learns for and its n-step return R, step count n, termination and last slot, from which the
learner's target y = R + gamma^n (1 - terminated) Q(s_n, .) follows (`common.learning.dqn`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from colloidnav.common.sim.reward import reached


class EpisodeSlots(Protocol):
    """Each stored episode's slots in arrival order (`services.replay.hindsight.EpisodeIndex`)."""

    def later(self, episode_ids: np.ndarray, slots: np.ndarray, offset: int) -> np.ndarray:
        """The slot `offset` places after each slot in its episode, -1 past the end."""
        ...

    def future(self, episode_ids: np.ndarray, slots: np.ndarray,
               rng: np.random.Generator) -> np.ndarray:
        """A uniform pick among each slot and the later slots of its episode, -1 if none."""
        ...


@dataclass(frozen=True)
class NStepReturn:
    """The return side of each sample's Bellman target (`n_step_return`)."""

    last: np.ndarray  # slot of the last step followed; its next state is s_n
    reward: np.ndarray  # float32: the n-step return R
    terminated: np.ndarray  # bool: the goal was reached within the n steps
    n_steps: np.ndarray  # uint8: n


def hindsight_goals(rows: dict[str, np.ndarray], episodes: EpisodeSlots, slots: np.ndarray,
                    goal: np.ndarray, her_k: float, rng: np.random.Generator) -> np.ndarray:
    """HER's "future" strategy: replace `goal` in place, for a k/(k+1) share of the samples,
    by the position a later step of the same episode reached; return the mask of those."""
    mask = np.zeros(len(slots), dtype=bool)
    if her_k <= 0:
        return mask
    picked = np.flatnonzero(rng.random(len(slots)) < her_k / (her_k + 1))
    if len(picked) == 0:
        return mask
    episode_ids = rows["episode_id"][slots[picked]]
    future = episodes.future(episode_ids, slots[picked], rng)
    # A future slot must still belong to the same episode (guards against actors that
    # reuse episode ids); otherwise the transition keeps its own goal.
    ok = future >= 0
    ok[ok] = rows["episode_id"][future[ok]] == episode_ids[ok]
    picked, future = picked[ok], future[ok]
    goal[picked] = rows["next_pose"][future, :2]
    mask[picked] = True
    return mask


def n_step_return(rows: dict[str, np.ndarray], episodes: EpisodeSlots, slots: np.ndarray,
                  goal: np.ndarray, relabelled: np.ndarray, n_step: int,
                  gamma: float) -> NStepReturn:
    """The return side of y = R + gamma^n (1 - terminated) Q(s_n, .) for each sample and
    the goal it learns for (its own or a relabelled one):

    - R: the sparse reward is paid only on arrival, so R = gamma^(k-1) when the goal is
      reached at step k <= n, else 0 (for a relabelled goal, arrival is recomputed from the
      stored next positions by the environment's own `reached`);
    - n: the steps followed along the stored episode, up to `n_step`; fewer on arrival, at
      the end of the stored episode or at a gap in its steps;
    - terminated: the goal was reached (no bootstrap); a time limit is not an arrival;
    - last: the slot of the last step, whose next state is s_n.
    """
    reward = rows["reward"][slots]
    terminated = rows["terminated"][slots]
    if relabelled.any():
        hit = reached(rows["next_pose"][slots[relabelled], :2], goal[relabelled])
        reward[relabelled] = hit.astype(np.float32)
        terminated[relabelled] = hit
    last, n_steps = slots, np.ones(len(slots), dtype=np.uint8)
    if n_step > 1:
        last, n_steps = _follow(rows, episodes, slots, goal, terminated, n_step)
        extended = last != slots  # followed beyond their first step
        reward[extended] = np.where(terminated[extended], gamma ** (n_steps[extended] - 1.0), 0.0)
    return NStepReturn(last=last, reward=reward, terminated=terminated, n_steps=n_steps)


def _follow(rows: dict[str, np.ndarray], episodes: EpisodeSlots, slots: np.ndarray,
            goal: np.ndarray, terminated: np.ndarray,
            n_step: int) -> tuple[np.ndarray, np.ndarray]:
    """Follow each sample up to n_step steps along its episode until it reaches its goal;
    sets `terminated` in place, returns the last slot and the step count. A sample stops
    early at the end of the stored episode or at a gap in its steps."""
    last = slots.copy()
    n_steps = np.ones(len(slots), dtype=np.uint8)
    active = ~terminated
    episode_ids, first_step = rows["episode_id"][slots], rows["step"][slots].astype(np.int64)
    for offset in range(1, n_step):
        going = np.flatnonzero(active)
        if len(going) == 0:
            break
        later = episodes.later(episode_ids[going], slots[going], offset)
        ok = later >= 0
        ok[ok] = (rows["episode_id"][later[ok]] == episode_ids[going[ok]]) & (
            rows["step"][later[ok]].astype(np.int64) == first_step[going[ok]] + offset
        )
        active[going[~ok]] = False
        going, later = going[ok], later[ok]
        last[going] = later
        n_steps[going] += 1
        hit = reached(rows["next_pose"][later, :2], goal[going])
        terminated[going] = hit
        active[going] = ~hit
    return last, n_steps
