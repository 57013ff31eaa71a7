"""Replay storage: preallocated ring arrays, FIFO eviction, priorities and HER sampling.

Stored rows are one-step transitions as actors send them; n-step returns are built at
sample time, for the goal each sample ends up with (`ReplayBuffer._n_step_return`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from colloidnav.common.config import Config, LearnerConfig, ReplayConfig
from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.common.sim.reward import reached
from colloidnav.common.sim.sensing import body_frame_goal_offset
from colloidnav.common.wire.messages import clamp_priorities
from colloidnav.common.wire.protocol import (
    CHUNK_FIELDS,
    NO_LABEL,
    OPTIONAL_FIELDS,
    TransitionChunk,
    packed_len,
)
from colloidnav.services.replay.hindsight import EpisodeIndex
from colloidnav.services.replay.id_index import IdIndex
from colloidnav.services.replay.sumtree import SumTree

PRIORITY_EPS = 1e-6
"""Added to |TD error| so that no transition gets probability zero."""


_REPLAY, _LEARNER = ReplayConfig(), LearnerConfig()


@dataclass(frozen=True)
class SamplingConfig:
    """How the buffer samples: the [replay] settings of `common.config` (same names, same
    defaults) and the learner's discount; `from_config` takes them from a run's config."""

    prioritized: bool = _REPLAY.prioritized
    """Proportional prioritised sampling; False samples uniformly."""
    alpha: float = _REPLAY.alpha
    """Priority exponent: P(i) ~ p_i^alpha."""
    beta: float = _REPLAY.beta
    """Importance-weight exponent: w_i = (N P(i))^-beta / max_j w_j."""
    her_k: float = _REPLAY.her_k
    """HER "future" ratio: a transition is relabelled with probability k / (k + 1)."""
    n_step: int = _REPLAY.n_step
    """Returns over up to n stored one-step transitions, built at sample time for the goal
    each sample ends up with (its own or a relabelled one)."""
    gamma: float = _LEARNER.gamma
    """Discount of the n-step returns (learner.gamma)."""
    shaping: float = _REPLAY.shaping
    """Weight k of the shaping potential Phi = k exp(-d / shaping_scale), d the distance to
    the goal (geodesic where the actor sent it, else Euclidean); 0 = the paper's reward."""
    shaping_scale: float = _REPLAY.shaping_scale
    """Length scale of the potential, in a."""

    def __post_init__(self) -> None:
        if not 1 <= self.n_step <= 255:  # n_steps travels as uint8
            raise ValueError(f"n_step must be in 1..255, not {self.n_step}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], not {self.gamma}")
        if not 0.0 <= self.shaping <= 1.0:
            raise ValueError(f"shaping must be in [0, 1], not {self.shaping}")
        if not self.shaping_scale > 0.0:
            raise ValueError(f"shaping_scale must be positive, not {self.shaping_scale}")

    @classmethod
    def from_config(cls, config: Config) -> SamplingConfig:
        r = config.replay
        return cls(prioritized=r.prioritized, alpha=r.alpha, beta=r.beta, her_k=r.her_k,
                   n_step=r.n_step, gamma=config.learner.gamma, shaping=r.shaping,
                   shaping_scale=r.shaping_scale)


@dataclass(frozen=True)
class NStepReturn:
    """The return side of each sample's Bellman target (`ReplayBuffer._n_step_return`)."""

    last: np.ndarray  # slot of the last step followed; its next state is s_n
    reward: np.ndarray  # float32: the n-step return R, shaping included
    terminated: np.ndarray  # bool: the goal was reached within the n steps
    n_steps: np.ndarray  # uint8: n


class ReplayBuffer:
    """Transitions in preallocated arrays indexed by slot; the oldest slot is overwritten first.

    Priority updates are addressed by transition id; an id whose transition was evicted is
    ignored, never applied to the transition now in its slot.
    """

    def __init__(
        self,
        capacity: int,
        *,
        width: int = SENSOR_WIDTH,
        sampling: SamplingConfig | None = None,
        seed: int | None = None,
    ) -> None:
        self.capacity = capacity
        self.width = width
        self.sampling = sampling or SamplingConfig()
        self.rng = np.random.default_rng(seed)
        self.planes = 1
        self.data: dict[str, np.ndarray] = {}
        self._allocate_images()
        for name, (dtype, trail) in CHUNK_FIELDS.items():
            if "bits" not in trail:
                self.data[name] = np.zeros((capacity, *trail), dtype=dtype)
        self.data["radius"] = np.zeros(capacity, dtype=np.float32)
        self.tree = SumTree(capacity)
        self.episodes = EpisodeIndex(capacity)
        self.ids = IdIndex(capacity)
        self.max_priority = 1.0
        self.size = 0
        self.next_slot = 0
        self.inserted = 0  # transitions ever inserted

    def _allocate_images(self) -> None:
        bits = packed_len(self.width, self.planes)
        for name in ("image", "next_image"):
            self.data[name] = np.zeros((self.capacity, bits), dtype=CHUNK_FIELDS[name][0])

    def adopt_planes(self, planes: int) -> bool:
        """Store images of `planes` bit planes from now on; only possible before the first
        insert (the actors' network decides, and it does not change during a run)."""
        if planes == self.planes:
            return True
        if self.inserted:
            return False
        self.planes = planes
        self._allocate_images()
        return True

    @property
    def nbytes(self) -> int:
        """Bytes held by the preallocated arrays (storage, trees, episode positions)."""
        arrays = [*self.data.values(), self.tree._sum, self.tree._min, self.episodes.position]
        return sum(a.nbytes for a in arrays) + self.ids.nbytes

    # ------------------------------------------------------------ insert and evict

    def insert(self, chunk: TransitionChunk) -> None:
        if not self.adopt_planes(chunk.planes):
            raise ValueError(f"chunk has {chunk.planes} image planes, the buffer {self.planes}")
        arrays = chunk.arrays()
        n = chunk.n
        if n > self.capacity:  # only the newest fit
            arrays = {k: v[-self.capacity :] for k, v in arrays.items()}
            n = self.capacity
        slots = (self.next_slot + np.arange(n)) % self.capacity
        occupied = slots[slots < self.size]
        if len(occupied):
            self._evict(occupied)
        for name, values in arrays.items():
            self.data[name][slots] = values
        self.data["radius"][slots] = chunk.radius
        self.tree.set(slots, np.full(n, self._leaf_priority(self.max_priority)))
        if self.ids.filled_after(n) > self.ids.max_filled:
            self._rebuild_ids()
        self.ids.insert(arrays["id"], slots)
        self.episodes.add(arrays["episode_id"], slots)
        self.next_slot = int((self.next_slot + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)
        self.inserted += n

    def _evict(self, slots: np.ndarray) -> None:
        self.ids.remove(self.data["id"][slots], slots)
        self.episodes.evict(self.data["episode_id"][slots], slots)

    def _arrival_order(self) -> np.ndarray:
        if self.size < self.capacity:
            return np.arange(self.size)
        return (self.next_slot + np.arange(self.capacity)) % self.capacity

    def _rebuild_ids(self) -> None:
        """Clear the id table's tombstones (rarely: after about capacity / 2 evictions)."""
        order = self._arrival_order()
        self.ids.rebuild(self.data["id"][order], order)

    # ------------------------------------------------------------ priorities

    def _leaf_priority(self, priority: np.ndarray | float) -> np.ndarray | float:
        return (np.asarray(priority) + PRIORITY_EPS) ** self.sampling.alpha

    def update_priorities(self, ids: np.ndarray, priorities: np.ndarray) -> int:
        """Set priorities (|TD error|) by id; return how many ids were still stored. Each
        priority is clamped to [0, MAX_PRIORITY] (NaN: 0, +inf: MAX_PRIORITY) first, so the
        sum tree and the max priority stay finite and bounded whoever sent them."""
        slots = self.ids.lookup(ids)
        rows = np.flatnonzero(slots >= 0)
        if len(rows) == 0:
            return 0
        slots = slots[rows]
        values = clamp_priorities(np.asarray(priorities, dtype=np.float64)[rows], floor=0.0)
        self.tree.set(slots, self._leaf_priority(values))
        self.max_priority = max(self.max_priority, float(values.max()))
        return len(rows)

    def slots_of(self, ids: np.ndarray) -> np.ndarray:
        """Slot of each id, -1 if not stored."""
        return self.ids.lookup(ids)

    # ------------------------------------------------------------ sampling

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """A batch in the wire layout of `common.wire.protocol.BATCH_FIELDS` (images packed)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        if self.sampling.prioritized:
            slots = self.rng.permutation(self.tree.sample(batch_size, self.rng))
            p = self.tree.get(slots)
            weights = (self.tree.min / p) ** self.sampling.beta
        else:
            slots = self.rng.integers(0, self.size, batch_size)
            weights = np.ones(batch_size)
        return self._gather(slots, weights)

    def _gather(self, slots: np.ndarray, weights: np.ndarray) -> dict[str, np.ndarray]:
        d = self.data
        pose = d["pose"][slots]
        goal = d["goal"][slots]
        relabelled = self._hindsight_goals(slots, goal)
        ret = self._n_step_return(slots, goal, relabelled, pose)
        # s and s_n in one call: the proxy target seen from both poses. The actor's planned
        # proxy holds for the episode's own goal; a relabelled goal (or a sender without
        # proxies, NaN) takes the straight line, clipped to the radius.
        both = np.concatenate([pose, d["next_pose"][ret.last]])
        planned = np.concatenate([d["proxy"][slots], d["next_proxy"][ret.last]])
        own = (np.tile(~relabelled, 2) & np.isfinite(planned).all(axis=1))[:, None]
        goals = np.where(own, planned, np.concatenate([goal, goal]))
        radius = np.tile(d["radius"][slots].astype(np.float64), 2)
        offsets = body_frame_goal_offset(
            both[:, 0], both[:, 1], both[:, 2], goals[:, 0], goals[:, 1], radius=radius
        )
        # the teacher's label holds for the goal it was computed for, not for a relabelled one
        teacher_action = np.where(relabelled, NO_LABEL, d["teacher_action"][slots]).astype(np.uint8)
        return {
            "ids": d["id"][slots],
            "image": d["image"][slots],
            "goal_offset": offsets[: len(slots)],
            "action": d["action"][slots],
            "reward": ret.reward,
            "next_image": d["next_image"][ret.last],
            "next_goal_offset": offsets[len(slots) :],
            "terminated": ret.terminated,
            "n_steps": ret.n_steps,
            "weights": weights.astype(np.float32),
            "relabelled": relabelled,
            "weights_version": d["weights_version"][slots],
            "goal": goal,
            "teacher_action": teacher_action,
        }

    def _n_step_return(
        self, slots: np.ndarray, goal: np.ndarray, relabelled: np.ndarray, pose: np.ndarray
    ) -> NStepReturn:
        """The return side of the Bellman target y = R + gamma^n (1 - terminated) Q(s_n, .)
        for each sample and its goal (own or relabelled); the learner's target class
        completes it (`services.learner.targets.DoubleDQNTarget`).

        - R: the sparse reward is paid only on arrival, so R = gamma^(k-1) when the goal is
          reached at step k <= n, else 0 (for a relabelled goal, arrival is recomputed from
          the stored next positions by the environment's own `reached`); plus the shaping
          gamma^n Phi(s_n) - Phi(s) when replay.shaping > 0;
        - n: the steps followed along the stored episode, up to replay.n_step; fewer on
          arrival, at the end of the stored episode or at a gap in its steps;
        - terminated: the goal was reached (no bootstrap); a time limit is not an arrival;
        - last: the slot of the last step, whose next state is s_n.
        """
        d = self.data
        reward = d["reward"][slots]
        terminated = d["terminated"][slots]
        if relabelled.any():
            hit = reached(d["next_pose"][slots[relabelled], :2], goal[relabelled])
            reward[relabelled] = hit.astype(np.float32)
            terminated[relabelled] = hit
        last, n_steps = slots, np.ones(len(slots), dtype=np.uint8)
        if self.sampling.n_step > 1:
            last, n_steps = self._extend(slots, goal, terminated)
            extended = last != slots  # followed beyond their first step
            reward[extended] = np.where(
                terminated[extended], self.sampling.gamma ** (n_steps[extended] - 1.0), 0.0
            )
        if self.sampling.shaping > 0:
            reward = reward + self._shaping(
                slots, last, goal, relabelled, terminated, n_steps, pose, d["next_pose"][last]
            )
        return NStepReturn(last=last, reward=reward, terminated=terminated, n_steps=n_steps)

    def _shaping(
        self,
        slots: np.ndarray,
        last: np.ndarray,
        goal: np.ndarray,
        relabelled: np.ndarray,
        terminated: np.ndarray,
        n_steps: np.ndarray,
        pose: np.ndarray,
        next_pose: np.ndarray,
    ) -> np.ndarray:
        """Potential-based shaping gamma^n Phi(s') - Phi(s), Phi = 0 once the goal is reached
        (Ng, Harada & Russell 1999: with one potential the optimal policy is unchanged and the
        signal is denser).

        The actor's geodesic distances hold for its own goal only; relabelled goals, and
        transitions without one, use the straight-line distance. With geodesic distances the
        learner thus sees two potentials for similar observations (own and relabelled
        goals), so the guarantee is only approximate; the straight line everywhere
        (actors with replay.shaping_geodesic = false) keeps it.
        """
        d = self.data
        cfg = self.sampling

        def distance(stored: np.ndarray, xy: np.ndarray) -> np.ndarray:
            euclid = np.hypot(*(xy[:, :2] - goal).T)
            return np.where(relabelled | np.isnan(stored), euclid, stored)

        d0 = distance(d["goal_distance"][slots], pose)
        d1 = distance(d["next_goal_distance"][last], next_pose)
        phi0 = cfg.shaping * np.exp(-d0 / cfg.shaping_scale)
        phi1 = np.where(terminated, 0.0, cfg.shaping * np.exp(-d1 / cfg.shaping_scale))
        return (cfg.gamma ** n_steps.astype(np.float64) * phi1 - phi0).astype(np.float32)

    def _extend(
        self, slots: np.ndarray, goal: np.ndarray, terminated: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Follow each sample up to n_step steps along its episode until it reaches its
        goal; sets `terminated` in place, returns the last slot and the step count. A sample
        stops early at the end of the stored episode or at a gap in its steps."""
        d = self.data
        last = slots.copy()
        n_steps = np.ones(len(slots), dtype=np.uint8)
        active = ~terminated
        episode_ids, first_step = d["episode_id"][slots], d["step"][slots].astype(np.int64)
        for offset in range(1, self.sampling.n_step):
            rows = np.flatnonzero(active)
            if len(rows) == 0:
                break
            later = self.episodes.later(episode_ids[rows], slots[rows], offset)
            ok = later >= 0
            ok[ok] = (d["episode_id"][later[ok]] == episode_ids[rows[ok]]) & (
                d["step"][later[ok]].astype(np.int64) == first_step[rows[ok]] + offset
            )
            active[rows[~ok]] = False
            rows, later = rows[ok], later[ok]
            last[rows] = later
            n_steps[rows] += 1
            hit = reached(d["next_pose"][later, :2], goal[rows])
            terminated[rows] = hit
            active[rows] = ~hit
        return last, n_steps

    def _hindsight_goals(self, slots: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Replace goals in place for a k/(k+1) share of the samples; return the mask."""
        k = self.sampling.her_k
        mask = np.zeros(len(slots), dtype=bool)
        if k <= 0:
            return mask
        rows = np.flatnonzero(self.rng.random(len(slots)) < k / (k + 1))
        if len(rows) == 0:
            return mask
        episode_ids = self.data["episode_id"][slots[rows]]
        future = self.episodes.future(episode_ids, slots[rows], self.rng)
        # A future slot must still belong to the same episode (guards against actors that
        # reuse episode ids); otherwise the transition keeps its own goal.
        ok = future >= 0
        ok[ok] = self.data["episode_id"][future[ok]] == episode_ids[ok]
        rows, future = rows[ok], future[ok]
        goal[rows] = self.data["next_pose"][future, :2]
        mask[rows] = True
        return mask

    # ------------------------------------------------------------ snapshot support

    def state(self) -> dict[str, np.ndarray]:
        """Arrays that restore this buffer: stored rows in arrival order plus priorities."""
        order = self._arrival_order()
        state = {name: a[order] for name, a in self.data.items()}
        state["priority"] = self.tree.get(order)
        state["meta"] = np.array([self.inserted, self.width, self.planes], dtype=np.int64)
        state["max_priority"] = np.array([self.max_priority])
        return state

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Load `state()` output into this (empty) buffer; keeps the newest rows if smaller."""
        n = min(len(state["id"]), self.capacity)
        rows = slice(len(state["id"]) - n, None)
        slots = np.arange(n)
        missing = set(self.data) - set(state) - set(OPTIONAL_FIELDS) - {"teacher_action"}
        if missing:
            raise ValueError(f"snapshot lacks fields {sorted(missing)}")
        for name, a in self.data.items():
            # fields newer than the snapshot read as unknown: goal distances, teacher labels
            unknown = NO_LABEL if name == "teacher_action" else np.nan
            a[slots] = state[name][rows] if name in state else unknown
        self.tree.set(slots, state["priority"][rows])
        self.ids.rebuild(self.data["id"][:n], slots)
        self.episodes = EpisodeIndex(self.capacity)
        if n:
            self.episodes.add(self.data["episode_id"][:n], slots)
        self.size = n
        self.next_slot = n % self.capacity
        self.inserted = int(state["meta"][0])
        self.max_priority = float(state["max_priority"][0])
