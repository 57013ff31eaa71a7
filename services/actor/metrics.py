"""The actor's Prometheus metrics (colloidnav_actor_*), labelled by actor id."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge

from colloidnav.common.metrics import register_service_metrics
from colloidnav.common.wire.weights import WeightsLinkMetrics


class ActorMetrics:
    def __init__(self, actor_id: int, registry: CollectorRegistry) -> None:
        labels = {"actor_id": str(actor_id)}
        r = registry
        register_service_metrics(r)
        self.env_steps = Counter(
            "colloidnav_actor_env_steps", "Particle control steps simulated", ["actor_id"],
            registry=r,
        ).labels(**labels)
        self._episodes = Counter(
            "colloidnav_actor_episodes", "Episodes finished", ["actor_id", "map"], registry=r
        )
        self._successes = Counter(
            "colloidnav_actor_successes", "Episodes that reached the target", ["actor_id", "map"],
            registry=r,
        )
        self.transitions_sent = Counter(
            "colloidnav_actor_transitions_sent",
            "Transitions handed to the replay client (delivered, or kept until acknowledged)",
            ["actor_id"], registry=r,
        ).labels(**labels)
        self.acknowledged = Counter(
            "colloidnav_actor_acknowledged_transitions",
            "Transitions the replay server acknowledged (stored durably, or held already)",
            ["actor_id"], registry=r,
        ).labels(**labels)
        resent = Counter(
            "colloidnav_actor_resent_chunks",
            "Chunks sent again: reason=reconnect (replay silent or restarted), "
            "reason=queue_full (refused by its backpressure, resent after a backoff)",
            ["actor_id", "reason"], registry=r,
        )
        self.resent = {
            reason: resent.labels(reason=reason, **labels) for reason in ("reconnect", "queue_full")
        }
        self.blocked = Counter(
            "colloidnav_actor_blocked_seconds", "Time spent waiting for replay credits",
            ["actor_id"], registry=r,
        ).labels(**labels)
        self.epsilon = Gauge(
            "colloidnav_actor_epsilon", "Mean exploration epsilon of this actor's particles",
            ["actor_id"], registry=r,
        ).labels(**labels)
        self.weights_version = Gauge(
            "colloidnav_actor_weights_version", "Version of the weights acting now",
            ["actor_id"], registry=r,
        ).labels(**labels)
        self.policy_lag = Gauge(
            "colloidnav_actor_policy_lag_seconds",
            "Age of the acting weights since the learner broadcast them (received)",
            ["actor_id"], registry=r,
        ).labels(**labels)
        self.teacher_beta = Gauge(
            "colloidnav_actor_teacher_beta", "Share of new episodes acted by the teacher",
            ["actor_id"], registry=r,
        ).labels(**labels)
        self.labelled = Counter(
            "colloidnav_actor_labelled_transitions",
            "Transitions sent with a teacher's action (their map is known)", ["actor_id"],
            registry=r,
        ).labels(**labels)
        self.distance_max = Gauge(
            "colloidnav_actor_curriculum_distance_max", "Upper start-target distance (a)",
            ["actor_id"], registry=r,
        ).labels(**labels)
        self.weights_link = WeightsLinkMetrics("actor", r, labels)
        self.actor_id = str(actor_id)

    def episodes_done(self, map_name: str, n: int, successes: int) -> None:
        if n:
            self._episodes.labels(self.actor_id, map_name).inc(n)
        if successes:
            self._successes.labels(self.actor_id, map_name).inc(successes)
