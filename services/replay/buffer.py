"""Replay storage: preallocated ring arrays, FIFO eviction, priorities and sampling.

Stored rows are one-step transitions as actors send them; each sample's goal (its own or a
hindsight one) and n-step return are built at sample time by the learning rule's array
functions (`common.learning.returns`).
"""

from __future__ import annotations

import numpy as np

from colloidnav.common.learning.returns import hindsight_goals, n_step_return
from colloidnav.common.learning.settings import SamplingConfig
from colloidnav.common.params import SENSOR_WIDTH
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
        self.data: dict[str, np.ndarray] = {}
        for name, (dtype, trail) in CHUNK_FIELDS.items():
            shape = [packed_len(width) if d == "bits" else d for d in trail]
            self.data[name] = np.zeros((capacity, *shape), dtype=dtype)
        self.data["radius"] = np.zeros(capacity, dtype=np.float32)
        self.tree = SumTree(capacity)
        self.episodes = EpisodeIndex(capacity)
        self.ids = IdIndex(capacity)
        self.max_priority = 1.0
        self.size = 0
        self.next_slot = 0
        self.inserted = 0  # transitions ever inserted

    @property
    def nbytes(self) -> int:
        """Bytes held by the preallocated arrays (storage, trees, episode positions)."""
        arrays = [*self.data.values(), self.tree._sum, self.tree._min, self.episodes.position]
        return sum(a.nbytes for a in arrays) + self.ids.nbytes

    # ------------------------------------------------------------ insert and evict

    def insert(self, chunk: TransitionChunk) -> None:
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
        return (np.asarray(priority) + PRIORITY_EPS) ** self.sampling.priority_exponent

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
            weights = (self.tree.min / p) ** self.sampling.importance_exponent
        else:
            slots = self.rng.integers(0, self.size, batch_size)
            weights = np.ones(batch_size)
        return self._gather(slots, weights)

    def _gather(self, slots: np.ndarray, weights: np.ndarray) -> dict[str, np.ndarray]:
        d = self.data
        pose = d["pose"][slots]
        goal = d["goal"][slots]
        cfg = self.sampling
        relabelled = hindsight_goals(d, self.episodes, slots, goal, cfg.her_k, self.rng)
        ret = n_step_return(d, self.episodes, slots, goal, relabelled, cfg.n_step, cfg.gamma)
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

    # ------------------------------------------------------------ snapshot support

    def state(self) -> dict[str, np.ndarray]:
        """Arrays that restore this buffer: stored rows in arrival order plus priorities."""
        order = self._arrival_order()
        state = {name: a[order] for name, a in self.data.items()}
        state["priority"] = self.tree.get(order)
        state["meta"] = np.array([self.inserted, self.width, 1], dtype=np.int64)  # 1 bit plane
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
