"""`colloidnav actor`: steps N particles epsilon-greedily and streams transitions to replay.

One transition's way starts here: the native vector env steps all particles in one kernel
call, one batched forward pass picks the greedy actions, the Ape-X ladder explores, and full
chunks go to the replay server (whose acknowledgements are the credits that pace us).
The replay client keeps each chunk until it is acknowledged and resends it after a replay
restart or a queue_full refusal; SIGTERM ends the run within `actor.shutdown_flush_s` (plus
a step), however the replay is doing, after handing over and flushing what it can.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import time
import zlib

import numpy as np
import torch
from prometheus_client import CollectorRegistry

from colloidnav.common.agent.network import (
    WeightsMismatch,
    build_network,
    greedy_actions,
    load_numpy_state_dict,
)
from colloidnav.common.baselines.teacher import (
    TEACHERS,
    FreeSpaceMDPCone,
    proxy_cone_actions,
    teacher_actions,
)
from colloidnav.common.choices import canonical_network
from colloidnav.common.cliutil import UsageError, apply_env_defaults
from colloidnav.common.config import (
    REPLAY_ADDRESS,
    WEIGHTS_ADDRESS,
    Config,
    ConfigError,
    add_config_arguments,
    load_config,
)
from colloidnav.common.logsetup import add_logging_arguments, setup_logging
from colloidnav.common.metrics import endpoint_tls, serve_metrics
from colloidnav.common.sim.envs import ColloidNavVectorEnv
from colloidnav.common.sim.geodesic import EpisodeDistances
from colloidnav.common.sim.mapgen import check_training_maps
from colloidnav.common.wire.keys import (
    ClientKeys,
    add_key_arguments,
    check_metrics_bind,
    is_loopback,
    load_client,
)
from colloidnav.common.wire.protocol import NO_LABEL, TransitionChunk, Weights, make_chunk
from colloidnav.common.wire.replay_client import ReplayClient, ReplayTimeout, ReplayUnavailable
from colloidnav.common.wire.weights import WeightsSubscriber
from colloidnav.services.actor.exploration import curriculum_range, epsilon_greedy, ladder_epsilons
from colloidnav.services.actor.metrics import ActorMetrics
from colloidnav.services.actor.seeding import compose_identity

log = logging.getLogger("colloidnav.actor")

WAIT_SLICE_S = 0.2
"""Longest wait for a replay credit before the actor checks for SIGTERM and new weights."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--replay", default=REPLAY_ADDRESS, help="replay server address")
    parser.add_argument(
        "--learner", default=WEIGHTS_ADDRESS, help="learner's weight broadcast address"
    )
    parser.add_argument(
        "--actor-id",
        type=int,
        default=None,
        help="this actor's id (default: derived from host name and pid)",
    )
    parser.add_argument("--metrics-port", type=int, default=0, help="metrics port (0 = any)")
    parser.add_argument("--seed", type=int, default=None, help="seed (default: from actor id)")
    parser.add_argument(
        "--max-steps", type=int, default=None, help="stop after this many vector steps"
    )
    add_key_arguments(parser)
    parser.add_argument(
        "--key-name", default="", metavar="NAME",
        help="use this actor's own key from --keys (actors/NAME.key_secret, from `colloidnav "
             "keys --actors N` or `keys add-actor NAME`) instead of the shared actor key",
    )
    add_logging_arguments(parser)
    apply_env_defaults(parser)


def advertised_host(replay_address: str) -> str:
    """Where Prometheus can reach our metrics: loopback when replay is local, else our name."""
    host = replay_address.split("://", 1)[-1].rsplit(":", 1)[0]
    if host in ("127.0.0.1", "localhost", "[::1]"):
        return "127.0.0.1"
    return os.environ.get("COLLOIDNAV_ADVERTISE_HOST", socket.gethostname())


def default_actor_id() -> int:
    return zlib.crc32(f"{socket.gethostname()}:{os.getpid()}".encode()) % 1_000_000


class ChunkBuffer:
    """Collects per-step arrays of all particles until a chunk is full."""

    FIELDS = ("episode_id", "step", "image", "next_image", "pose", "next_pose", "goal",
              "action", "reward", "terminated", "truncated", "teacher_action", "proxy",
              "next_proxy")

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        """Drop what was collected."""
        self.parts: dict[str, list[np.ndarray]] = {k: [] for k in self.FIELDS}
        self.size = 0

    def add(self, **arrays: np.ndarray) -> None:
        for k in self.FIELDS:
            self.parts[k].append(arrays[k])
        self.size += len(arrays["action"])

    def pop_transitions(self) -> dict[str, np.ndarray]:
        """Everything collected since the last call, one array per field; empties the buffer."""
        out = {k: np.concatenate(v) for k, v in self.parts.items()}
        self.clear()
        return out


class Actor:
    def __init__(self, *, config: Config, actor_id: int, replay: str, learner: str,
                 metrics: ActorMetrics, seed: int, replay_keys: ClientKeys | None = None,
                 weights_keys: ClientKeys | None = None) -> None:
        cfg = config.actor
        try:
            check_training_maps(list(cfg.maps))
        except ValueError as e:
            raise ConfigError(f"actor.maps: {e}") from None
        if cfg.teacher not in TEACHERS:
            raise ConfigError(f"actor.teacher must be one of {', '.join(TEACHERS)}, "
                              f"not {cfg.teacher!r}")
        self.config = config
        self.actor_id = actor_id
        self.rng = np.random.default_rng(seed)
        self.epsilons = ladder_epsilons(
            cfg.epsilon, cfg.epsilon_alpha, cfg.ladder_size, cfg.num_envs, actor_id
        )
        self.arch = config.learner.network
        torch.manual_seed(seed)
        self.net = build_network(self.arch, config.env.sensor_width).eval()
        self.env = ColloidNavVectorEnv(
            cfg.num_envs,
            list(cfg.maps),
            map_weights=list(cfg.map_weights),
            physics=config.env.physics,
            max_episode_steps=config.env.max_episode_steps,
            distance_range=tuple(cfg.curriculum_start),
            sensor_width=config.env.sensor_width,
            fresh_map_slots=cfg.fresh_map_slots,
            episodes_per_map=cfg.episodes_per_map,
            proxy=config.env.proxy,
        )
        self.version = -1
        self.learner_updates = 0
        # Ids stay unique across restarts of the same actor id: a random incarnation prefix.
        self.incarnation = int.from_bytes(os.urandom(4), "little")
        # The chunk stream: the actor id above the incarnation (the replay lists it per stream)
        stream = ((actor_id & 0xFFFFFFFF) << 32) | self.incarnation
        self.replay = ReplayClient(replay, timeout_s=10.0, stream=stream, keys=replay_keys)
        self.weights = WeightsSubscriber(learner, heartbeat_s=config.learner.weights_heartbeat_s,
                                         keys=weights_keys)
        self.metrics = metrics
        metrics.weights_link.follow(self.weights)
        self._unsent: list[TransitionChunk] = []  # not taken by the client when SIGTERM came
        self._counted = {"acknowledged": 0, "reconnect": 0, "queue_full": 0}
        self.next_id = 0
        self.buffer = ChunkBuffer()
        self.stop = False
        self.steps = 0
        self.metrics_address = ""
        self._last_heartbeat = 0.0
        self.obs, _ = self.env.reset(seed=seed)
        # Geodesic distance fields (a Dijkstra per episode) for the geodesic teacher
        self.teacher = cfg.teacher != "none"
        self.cone = FreeSpaceMDPCone()
        self.distances = (
            EpisodeDistances(self.env.maps, cfg.num_envs) if cfg.teacher == "geodesic" else None
        )
        self._refresh_distances()
        # particles whose episode the teacher acts in (a share teacher_beta of new episodes)
        self.by_teacher = np.zeros(cfg.num_envs, dtype=bool)
        self._draw_teacher_episodes(np.ones(cfg.num_envs, dtype=bool))
        metrics.epsilon.set(float(self.epsilons.mean()))

    def _refresh_distances(self) -> None:
        """The geodesic teacher's distance fields for the episodes now running."""
        env = self.env
        if self.distances is not None:
            self.distances.refresh(env.episode_ids, env.map_index, env.goal)

    def teacher_beta(self) -> float:
        cfg = self.config.actor
        if not self.teacher:
            return 0.0
        progress = self.steps * cfg.num_envs / max(cfg.teacher_beta_env_steps, 1)
        return cfg.teacher_beta * max(0.0, 1.0 - progress)

    def _draw_teacher_episodes(self, new: np.ndarray) -> None:
        beta = self.teacher_beta()
        self.by_teacher[new] = self.rng.random(int(new.sum())) < beta
        self.metrics.teacher_beta.set(beta)

    def teacher_actions(self) -> np.ndarray:
        """uint8 (n,): the teacher's action in each particle's current state, NO_LABEL
        where it does not know the map (free space) or has no teacher; the `proxy` teacher
        labels every state, by the cone towards the observation's proxy point."""
        env = self.env
        if self.config.actor.teacher == "proxy":
            return proxy_cone_actions(self.cone, env.pose, env.proxy_point)
        if not self.teacher or self.distances is None:
            return np.full(env.num_envs, NO_LABEL, dtype=np.uint8)
        direction, distance = self.distances.descent(env.pose[:, :2], env.goal)
        return teacher_actions(self.cone, env.pose[:, 2], direction, distance)

    def poll_weights(self) -> None:
        weights = self.weights.poll()
        if weights is not None:
            try:
                self._load(weights)
            except WeightsMismatch as e:  # keep acting on the weights we have
                self.weights.refuse(str(e))
        self.metrics.weights_link.update()

    def _load(self, weights: Weights) -> None:
        """Act on `weights`; WeightsMismatch (nothing changed) if they do not fit."""
        net = self.net
        if canonical_network(weights.arch) != self.arch:
            try:
                net = build_network(weights.arch, self.config.env.sensor_width).eval()
            except ValueError as e:  # a network this version does not know
                raise WeightsMismatch(str(e)) from None
        load_numpy_state_dict(net, weights.tensors)
        if net is not self.net:
            log.info("learner switched network to %s", weights.arch)
            self.arch, self.net = canonical_network(weights.arch), net.eval()
        self.version = weights.version
        self.metrics.weights_version.set(self.version)

    def update_curriculum(self) -> None:
        cfg = self.config.actor
        progress = self.steps * cfg.num_envs / max(cfg.curriculum_env_steps, 1)
        lo, hi = curriculum_range(progress, tuple(cfg.curriculum_start), tuple(cfg.curriculum_end))
        self.env.set_distance_range((lo, hi))
        self.metrics.distance_max.set(hi)

    def step(self) -> None:
        env = self.env
        greedy = greedy_actions(self.net, self.obs["image"], self.obs["goal_offset"])
        actions = epsilon_greedy(greedy, self.epsilons, self.rng)
        teacher_action = self.teacher_actions()
        by_teacher = self.by_teacher & (teacher_action != NO_LABEL)
        actions = np.where(by_teacher, teacher_action, actions)
        pose, goal, proxy = env.pose.copy(), env.goal.copy(), env.proxy_point.copy()
        episode_id, step_index = env.episode_ids.copy(), env.steps.copy()
        map_index = env.map_index.copy()
        obs, reward, terminated, truncated, info = env.step(actions)
        done = terminated | truncated
        next_image = obs["image"]
        if done.any():
            next_image = np.where(done[:, None, None], info["final_obs"]["image"], next_image)
            for m in np.unique(map_index[done]):
                sel = done & (map_index == m)
                self.metrics.episodes_done(
                    env.maps[m].name, int(sel.sum()), int((terminated & sel).sum())
                )
        next_pose = np.concatenate([info["position"], info["orientation"][:, None]], axis=1)
        if done.any():
            self._refresh_distances()  # the teacher's fields for the new episodes
            self._draw_teacher_episodes(done)
        transitions = dict(
            episode_id=(self.incarnation << 32) | episode_id.astype(np.uint64),
            step=step_index,
            image=self.obs["image"],
            next_image=next_image,
            pose=pose,
            next_pose=next_pose,
            goal=goal,
            action=actions,
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            teacher_action=teacher_action,
            proxy=proxy,
            next_proxy=info["proxy"],
        )
        self.metrics.labelled.inc(int((teacher_action != NO_LABEL).sum()))
        self.buffer.add(**transitions)
        self.obs = obs
        self.steps += 1
        self.metrics.env_steps.inc(env.num_envs)
        if self.buffer.size >= self.config.actor.chunk_size:
            self.send(self.buffer.pop_transitions())

    def _chunk(self, arrays: dict[str, np.ndarray]) -> TransitionChunk:
        n = len(arrays["action"])
        ids = (np.uint64(self.incarnation) << np.uint64(32)) + np.arange(
            self.next_id, self.next_id + n, dtype=np.uint64
        )
        self.next_id += n
        return make_chunk(
            ids=ids,
            actor_id=self.actor_id,
            weights_version=self.version,
            width=self.config.env.sensor_width,
            radius=None,  # the default proxy radius
            **arrays,
        )

    def send(self, arrays: dict[str, np.ndarray]) -> None:
        """Hand a chunk to the replay client, waiting for a credit (the replay's pace, or its
        return after a restart); on SIGTERM the chunk waits for `finish` instead."""
        chunk = self._chunk(arrays)
        t0 = time.monotonic()
        warned = False
        while not self.stop:
            try:
                self.replay.insert(chunk, max_wait_s=WAIT_SLICE_S)
                self.metrics.transitions_sent.inc(chunk.n)
                break
            except ReplayTimeout:
                pass  # no credit yet
            except ReplayUnavailable as e:
                if not warned:
                    log.warning("replay unavailable (%s); holding %d chunks, retrying", e,
                                self.replay.pending_inserts + 1)
                    warned = True
            self.poll_weights()
        else:
            self._unsent.append(chunk)
        if warned and not self.stop:
            log.info("replay reachable again")
        self.metrics.blocked.inc(time.monotonic() - t0)
        self.count_delivery()

    def count_delivery(self) -> None:
        """Carry the replay client's delivery counters into the metrics."""
        client, m = self.replay, self.metrics
        now = {"acknowledged": client.acknowledged_transitions,
               "reconnect": client.resent_chunks, "queue_full": client.queue_full_retries}
        m.acknowledged.inc(now["acknowledged"] - self._counted["acknowledged"])
        for reason in ("reconnect", "queue_full"):
            m.resent[reason].inc(now[reason] - self._counted[reason])
        self._counted = now

    def finish(self) -> None:
        """Hand over what is left and wait up to actor.shutdown_flush_s for the replay to
        acknowledge it; what it has not acknowledged by then is lost (logged)."""
        if self.buffer.size:
            self._unsent.append(self._chunk(self.buffer.pop_transitions()))
        deadline = time.monotonic() + self.config.actor.shutdown_flush_s
        try:
            while self._unsent:
                self.replay.insert(self._unsent[0], max_wait_s=deadline - time.monotonic())
                self.metrics.transitions_sent.inc(self._unsent.pop(0).n)
            self.replay.flush(max_wait_s=max(0.0, deadline - time.monotonic()))
        except (ReplayTimeout, ReplayUnavailable) as e:
            lost = self.replay.pending_transitions + sum(c.n for c in self._unsent)
            log.warning("exiting with %d transitions the replay has not acknowledged (%s)",
                        lost, e)
        self.count_delivery()

    def heartbeat(self) -> None:
        """Tell the replay server we are alive and where our metrics are (for Prometheus)."""
        self._last_heartbeat = time.monotonic()
        stats = {"env_steps": self.steps * self.env.num_envs, "weights_version": self.version}
        try:
            self.replay.heartbeat("actor", str(self.actor_id), stats, self.metrics_address)
        except Exception as e:  # a heartbeat is best effort; inserts report real trouble
            log.debug("heartbeat failed: %s", e)

    def run(self, max_steps: int | None = None) -> None:
        self.update_curriculum()
        while not self.stop and (max_steps is None or self.steps < max_steps):
            self.poll_weights()
            if time.monotonic() - self._last_heartbeat > self.config.actor.heartbeat_s:
                self.heartbeat()
            self.step()
            self.metrics.policy_lag.set(time.monotonic() - self.weights.received_at)
            if self.steps % 50 == 0:
                self.update_curriculum()
        if self.stop or max_steps is None:  # stopping: hand over what is left
            self.finish()

    def close(self) -> None:
        self.replay.close()
        self.weights.close()


def run(args: argparse.Namespace) -> int:
    setup_logging("actor", args.log_level, args.log_format)
    torch.set_num_threads(1)
    config = load_config(args.config, args.set)
    replica = compose_identity() if args.actor_id is None and args.seed is None else None
    if replica is not None:  # a compose replica: id and seed from its index and the run seed
        actor_id, seed = replica
    else:
        actor_id = default_actor_id() if args.actor_id is None else args.actor_id
        seed = actor_id * 7919 + 1 if args.seed is None else args.seed
    check_metrics_bind(args)
    tls = endpoint_tls(args)
    replay_keys = weights_keys = None
    if args.key_name and args.keys is None:
        raise UsageError("--key-name needs --keys DIR (the key set holding actors/NAME)")
    if args.keys is not None:
        replay_keys = load_client(args.keys, "actor", "replay", args.key_name)
        weights_keys = load_client(args.keys, "actor", "weights", args.key_name)
    registry = CollectorRegistry()
    metrics = ActorMetrics(actor_id, registry)
    port = serve_metrics(args.metrics_port, registry, args.metrics_addr, tls=tls)
    actor = Actor(config=config, actor_id=actor_id, replay=args.replay, learner=args.learner,
                  metrics=metrics, seed=seed, replay_keys=replay_keys,
                  weights_keys=weights_keys)
    actor.metrics_address = f"{advertised_host(args.replay)}:{port}"
    if not actor.metrics_address.startswith("127.0.0.1:") and is_loopback(args.metrics_addr):
        log.warning("metrics bind %s only, so %s cannot be scraped from elsewhere "
                    "(--metrics-addr 0.0.0.0 --metrics-public)", args.metrics_addr,
                    actor.metrics_address)

    def stop(signum: int, _frame: object) -> None:
        actor.stop = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    log.info("actor %d: %d particles on %s; replay %s; weights %s; metrics :%d",
             actor_id, config.actor.num_envs, ",".join(config.actor.maps), args.replay,
             args.learner, port)
    try:
        actor.run(args.max_steps)
    finally:
        actor.close()
    log.info("actor %d stopped after %d steps", actor_id, actor.steps)
    return 0
