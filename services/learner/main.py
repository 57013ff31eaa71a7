"""`colloidnav learner`: pulls batches from replay, updates, sends priorities, publishes weights.

The loop: a background thread keeps batches ready (`PrefetchingSampler`), so an update never
waits on the network while replay can serve; each update's |TD errors| go back as the new
priorities of the sampled ids; every `publish_period` updates the online weights go out on a
PUB socket with a growing version number, with a small heartbeat in between when no weights
went out for `weights_heartbeat_s`. Checkpoints are written every
`checkpoint_interval_s` and on SIGTERM / SIGINT; `--resume` continues from the newest one
that reads back whole (updates, weights version, optimiser state and all), setting damaged
ones aside.

Nothing non-finite gets through: an update whose batch, loss or gradient holds a NaN or inf,
or whose batch holds an action, teacher action or step count out of range, is skipped and
counted (colloidnav_learner_skipped_updates_total{reason}); the priorities sent back are
clamped to [MIN_PRIORITY, MAX_PRIORITY]; weights that are not finite are never published or
checkpointed (colloidnav_learner_withheld_weights_total) and the learner rolls back to the
newer of its newest good checkpoint and the copy it kept of the weights it last published
(networks and optimiser, in memory: a run without a checkpoint folder recovers too). A
checkpoint that cannot be written (a full disk) is logged and counted
(colloidnav_learner_checkpoint_errors_total) and tried again at the next interval.
"""

from __future__ import annotations

import argparse
import copy
import logging
import queue
import signal
import time
from pathlib import Path
from typing import Any

import torch
from prometheus_client import CollectorRegistry, Counter, Gauge

from colloidnav.common.agent.network import state_dict_to_numpy
from colloidnav.common.cliutil import apply_env_defaults
from colloidnav.common.config import (
    REPLAY_ADDRESS,
    WEIGHTS_ADDRESS,
    Config,
    add_config_arguments,
    load_config,
)
from colloidnav.common.learning import build_learner
from colloidnav.common.logsetup import add_logging_arguments, setup_logging
from colloidnav.common.metrics import endpoint_tls, register_service_metrics, serve_metrics
from colloidnav.common.wire.keys import (
    REFUSAL_REASONS,
    ClientKeys,
    ServerKeys,
    add_key_arguments,
    check_bind,
    check_metrics_bind,
    load_client,
    load_server,
)
from colloidnav.common.wire.messages import clamp_priorities
from colloidnav.common.wire.replay_client import (
    PrefetchingSampler,
    ReplayClient,
    ReplayError,
    ReplayUnavailable,
)
from colloidnav.common.wire.weights import WeightsPublisher
from colloidnav.common.wire.zap import revive_dead
from colloidnav.services.learner.checkpoint import (
    load_newest_checkpoint,
    non_finite_entry,
    record_weights_version,
    recorded_weights_version,
    save_checkpoint,
)

log = logging.getLogger("colloidnav.learner")

IDLE_PUBLISH_S = 1.0
"""While no batch arrives, re-send the current weights this often (for actors joining late)."""
SKIP_REASONS = {
    "batch": "non-finite batch",
    "range": "batch value out of range",
    "loss": "non-finite loss",
    "gradient": "non-finite gradient",
}
"""Label values of colloidnav_learner_skipped_updates_total{reason}, with what they mean."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    add = parser.add_argument
    add("--replay", default=REPLAY_ADDRESS, help="replay server address")
    add("--bind", default=WEIGHTS_ADDRESS,
      help="PUB endpoint the weights are published on (tcp://0.0.0.0:PORT: every interface)")
    add("--checkpoint-dir", type=Path, default=None,
        help="checkpoint folder (none: no checkpoints)")
    add("--resume", action="store_true", help="continue from the newest checkpoint, if any")
    add("--device", default=None, help="override learner.device: cpu, cuda, cuda:N, auto")
    add("--metrics-port", type=int, default=0, help="Prometheus port (0 = any free; -1 = off)")
    add("--max-updates", type=int, default=None, help="stop after this many updates in total")
    add_key_arguments(parser)
    add_logging_arguments(parser)
    add("--torch-threads", type=int, default=1,
      help="torch intra-op CPU threads (1: the actors keep the other cores)")
    apply_env_defaults(parser)


class LearnerMetrics:
    def __init__(self, registry: CollectorRegistry) -> None:
        r = registry
        register_service_metrics(r)
        self.updates = Counter("colloidnav_learner_updates", "Gradient updates", registry=r)
        self.samples = Counter(  # rate() of it is the learner's throughput
            "colloidnav_learner_samples", "Transitions consumed by updates", registry=r
        )
        self.loss = Gauge("colloidnav_learner_loss", "Loss of the latest update", registry=r)
        self.mean_q = Gauge(
            "colloidnav_learner_mean_q", "Mean Q(s, a) of the latest batch", registry=r
        )
        self.weights_version = Gauge(
            "colloidnav_learner_weights_version", "Version of the weights last published",
            registry=r,
        )
        self.wait = Counter(
            "colloidnav_learner_batch_wait_seconds", "Time the update loop waited for a batch",
            registry=r,
        )
        self.checkpoints = Counter(
            "colloidnav_learner_checkpoints", "Checkpoints written", registry=r
        )
        self.margin_loss = Gauge(
            "colloidnav_learner_margin_loss",
            "Large-margin (teacher) loss of the latest batch's labelled transitions", registry=r,
        )
        self.teacher_agreement = Gauge(
            "colloidnav_learner_teacher_agreement_ratio",
            "Share of the latest batch's labelled states whose greedy action is the teacher's",
            registry=r,
        )
        self.skipped = Counter(
            "colloidnav_learner_skipped_updates",
            "Updates skipped because the batch, loss or gradient was not finite (reason=range: "
            "a batch value out of range)", ["reason"],
            registry=r,
        )
        for reason in SKIP_REASONS:
            self.skipped.labels(reason=reason)
        self.withheld = Counter(
            "colloidnav_learner_withheld_weights",
            "Times non-finite weights were held back from a publish or a checkpoint", ["at"],
            registry=r,
        )
        for at in ("publish", "checkpoint"):
            self.withheld.labels(at=at)
        self.checkpoint_errors = Counter(
            "colloidnav_learner_checkpoint_errors",
            "Checkpoint files that failed: op=write (e.g. a full disk), op=restore (damaged "
            "file set aside)", ["op"], registry=r,
        )
        for op in ("write", "restore"):
            self.checkpoint_errors.labels(op=op)
        self.auth_refused = Counter(
            "colloidnav_learner_weights_auth_refused",
            "subscribers refused at the CURVE handshake of the weight broadcast: "
            "reason=unknown_key or handshake (no keys, or another server's key)", ["reason"],
            registry=r,
        )
        for reason in REFUSAL_REASONS:
            self.auth_refused.labels(reason=reason)
        self.zap_restarts = Counter(
            "colloidnav_learner_zap_restarts", "ZAP handler threads restarted after they "
            "died (subscribers' handshakes meanwhile are refused)", registry=r,
        )


class Learner:
    """The service: one DoubleDQN, a prefetching replay sampler and a weights publisher."""

    def __init__(
        self, *, config: Config, replay: str, bind: str, metrics: LearnerMetrics,
        checkpoint_dir: Path | None = None, resume: bool = False, device: str | None = None,
        replay_keys: ClientKeys | None = None, weights_keys: ServerKeys | None = None,
    ) -> None:
        self.config = config
        self.replay_address = replay
        self.replay_keys = replay_keys
        self.metrics = metrics
        self.checkpoint_dir = checkpoint_dir
        self.dqn = build_learner(config, device)
        self.weights_version = 0
        self.env_steps = 0  # transitions the replay server had received, at the last check
        self._env_steps_at = 0.0
        if checkpoint_dir is not None:
            if resume:
                self._resume(checkpoint_dir)
            # Versions published before a kill -9 (even before any checkpoint) reached actors,
            # which take only newer ones: continue above them.
            self.weights_version = max(
                self.weights_version, recorded_weights_version(checkpoint_dir)
            )
            log.info("weights versions continue after %d", self.weights_version)
        self.publisher = WeightsPublisher(
            bind, heartbeat_s=config.learner.weights_heartbeat_s, keys=weights_keys,
            on_refused=lambda reason: metrics.auth_refused.labels(reason=reason).inc(),
        )
        self.sampler = PrefetchingSampler(
            replay, config.learner.batch_size, depth=config.learner.prefetch, keys=replay_keys
        )
        self.stop = False
        self._skips = 0
        self._good: dict[str, Any] | None = None
        """`DoubleDQN.state_dict()` as last published (finite), to roll back to."""
        self._last_checkpoint = time.monotonic()
        self._last_publish = 0.0
        self._next_zap_check = 0.0

    def _resume(self, directory: Path) -> None:
        ckpt = self._load_newest(directory)
        if ckpt is None:
            log.info("no checkpoint in %s: starting fresh", directory)
            return
        self.weights_version = ckpt.counters.get("weights_version", 0)
        self.env_steps = ckpt.counters.get("env_steps", 0)
        log.info("resumed %s: updates=%d", ckpt.path.name, self.dqn.updates)

    def _load_newest(self, directory: Path) -> Any | None:
        """The newest checkpoint that loads, loaded into the learner; damaged ones counted."""
        ckpt, skipped = load_newest_checkpoint(directory, learner=self.dqn)
        if skipped:
            self.metrics.checkpoint_errors.labels(op="restore").inc(len(skipped))
        return ckpt

    def _weights_ok(self, at: str) -> bool:
        """True when the networks are finite; otherwise count, log and roll back."""
        if self.dqn.weights_finite():
            return True
        self.metrics.withheld.labels(at=at).inc()
        source = self._roll_back()
        if source is None:
            log.error("weights not finite at %s: withheld (no good checkpoint or published "
                      "weights to go back to)", at)
        else:
            log.error("weights not finite at %s: withheld; rolled back to %s (updates=%d)",
                      at, source, self.dqn.updates)
        return False

    def _roll_back(self) -> str | None:
        """Load the newer of the newest good checkpoint and the last published state (the
        checkpoint on a tie); what was loaded, or None where there is neither."""
        candidates: list[tuple[int, str, dict[str, Any]]] = []
        if self.checkpoint_dir is not None:
            ckpt, skipped = load_newest_checkpoint(self.checkpoint_dir)  # validated only
            if skipped:
                self.metrics.checkpoint_errors.labels(op="restore").inc(len(skipped))
            if ckpt is not None:
                updates = int(ckpt.learner.get("updates", ckpt.counters.get("updates", 0)))
                candidates.append((updates, ckpt.path.name, ckpt.learner))
        if self._good is not None:  # a copy: the optimiser would share the kept tensors
            candidates.append((int(self._good["updates"]), "the last published weights",
                               copy.deepcopy(self._good)))
        if not candidates:
            return None
        _updates, source, state = max(candidates, key=lambda c: c[0])
        self.dqn.load_state_dict(state)
        return source

    def _keep_good(self) -> None:
        """Keep a copy of the (finite) state just published, unless nothing changed since
        the last one or the optimiser state is not finite."""
        if self._good is not None and self._good["updates"] == self.dqn.updates:
            return
        state = self.dqn.state_dict()
        if non_finite_entry(state["optimizer"]) is None:
            self._good = copy.deepcopy(state)

    def publish(self, new_version: bool = True) -> None:
        if not self._weights_ok("publish"):
            self._last_publish = time.monotonic()  # actors keep the last good weights
            return
        if new_version:
            self.weights_version += 1
        tensors = state_dict_to_numpy(self.dqn.acting)
        if time.monotonic() - self._env_steps_at > 10.0:  # for the evaluator's log
            self.env_steps = self._replay_inserted() or self.env_steps
            self._env_steps_at = time.monotonic()
        meta = {"updates": self.dqn.updates, "env_steps": self.env_steps, "time": time.time()}
        self.publisher.publish(self.weights_version, self.dqn.config.network, tensors, meta)
        self._keep_good()
        if new_version and self.checkpoint_dir is not None:
            try:
                record_weights_version(self.checkpoint_dir, self.weights_version)
            except OSError as exc:  # a full disk: the next publish writes it again
                log.warning("could not record weights version %d: %s",
                            self.weights_version, exc)
        self.metrics.weights_version.set(self.weights_version)
        self._last_publish = time.monotonic()

    def checkpoint(self) -> Path | None:
        self._last_checkpoint = time.monotonic()
        if self.checkpoint_dir is None:
            return None
        if not self._weights_ok("checkpoint"):  # the good checkpoints on disk stay
            return None
        self.env_steps = self._replay_inserted() or self.env_steps
        try:
            path = save_checkpoint(
                self.checkpoint_dir,
                learner=self.dqn,
                counters={"weights_version": self.weights_version, "env_steps": self.env_steps},
                config=self.config.to_dict(),
                keep=self.config.learner.keep_checkpoints,
            )
        except OSError as exc:  # e.g. a full disk: keep learning, try at the next interval
            self.metrics.checkpoint_errors.labels(op="write").inc()
            log.error("checkpoint failed (next try in %.0f s): %s",
                      self.config.learner.checkpoint_interval_s, exc)
            return None
        self.metrics.checkpoints.inc()
        log.info("checkpoint %s", path.name)
        return path

    def _replay_inserted(self) -> int:
        try:
            with ReplayClient(self.replay_address, timeout_s=1.0, keys=self.replay_keys) as client:
                return int(client.info(max_wait_s=1.0).get("inserted", 0))
        except Exception:  # the count is informative only; never fail a checkpoint for it
            return 0

    def run(self, max_updates: int | None = None) -> None:
        self.publish()  # actors act on the current weights right away
        while not self.stop and (max_updates is None or self.dqn.updates < max_updates):
            batch = self._next_batch()
            if batch is not None:
                self.learn(batch)
            self.publisher.heartbeat()  # when no weights went out for a while
            now = time.monotonic()
            if now >= self._next_zap_check:
                self.metrics.zap_restarts.inc(len(revive_dead()))
                self._next_zap_check = now + 1.0
            if now - self._last_checkpoint >= self.config.learner.checkpoint_interval_s:
                self.checkpoint()
        self.publish()

    def _next_batch(self) -> Any | None:
        t0 = time.monotonic()
        try:
            return self.sampler.get(timeout=0.25)
        except queue.Empty:
            if time.monotonic() - self._last_publish >= IDLE_PUBLISH_S:
                self.publish(new_version=False)
            return None
        except (ReplayUnavailable, ReplayError) as error:
            if getattr(error, "reason", "") == "non_finite":  # a batch refused on decoding
                self.metrics.skipped.labels(reason="batch").inc()
            log.warning("replay: %s", error)
            return None
        finally:
            self.metrics.wait.inc(time.monotonic() - t0)

    def learn(self, batch: Any) -> None:
        out = self.dqn.update(batch)
        if "skipped" in out:  # an unusable batch, loss or gradient: nothing was applied
            self.metrics.skipped.labels(reason=out["skipped"]).inc()
            self._skips += 1
            if self._skips in (1, 10, 100) or self._skips % 1000 == 0:
                log.warning("skipped update (%s): %d skipped so far",
                            SKIP_REASONS.get(out["skipped"], out["skipped"]), self._skips)
            return
        self.sampler.update_priorities(batch.ids, clamp_priorities(out["td_errors"]))
        self.metrics.updates.inc()
        self.metrics.samples.inc(len(batch))
        self.metrics.loss.set(out["loss"])
        self.metrics.mean_q.set(out["mean_q"])
        if "margin_loss" in out:
            self.metrics.margin_loss.set(out["margin_loss"])
            self.metrics.teacher_agreement.set(out["teacher_agreement"])
        if self.dqn.updates % self.config.learner.publish_period == 0:
            self.publish()

    def close(self) -> None:
        self.sampler.close()
        self.publisher.close()


def run(args: argparse.Namespace) -> int:
    setup_logging("learner", args.log_level, args.log_format)
    torch.set_num_threads(max(1, args.torch_threads))
    config = load_config(args.config, args.set)
    replay_keys = weights_keys = None
    if args.keys is not None:
        replay_keys = load_client(args.keys, "learner", "replay")
        weights_keys = load_server(args.keys, "weights")
    secured = args.keys is not None
    check_bind(args.bind, keys=secured, insecure=args.insecure, what="the weight broadcast")
    if args.metrics_port >= 0:
        check_metrics_bind(args)
    tls = endpoint_tls(args)
    registry = CollectorRegistry()
    metrics = LearnerMetrics(registry)
    learner = Learner(
        config=config, replay=args.replay, bind=args.bind, metrics=metrics,
        checkpoint_dir=args.checkpoint_dir, resume=args.resume, device=args.device,
        replay_keys=replay_keys, weights_keys=weights_keys,
    )

    def stop(signum: int, _frame: object) -> None:
        learner.stop = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    port = (serve_metrics(args.metrics_port, registry, args.metrics_addr, tls=tls)
            if args.metrics_port >= 0 else -1)
    log.info("network=%s device=%s replay=%s weights=%s metrics :%d", config.learner.network,
             learner.dqn.device, args.replay, args.bind, port)
    try:
        learner.run(args.max_updates)
    finally:
        learner.checkpoint()  # also on SIGTERM: the loop ends, this runs
        learner.close()
    log.info("stopped after %d updates, weights version %d", learner.dqn.updates,
             learner.weights_version)
    return 0
