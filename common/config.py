"""One TOML config for every hyperparameter, with documented defaults.

Precedence, lowest first: the defaults below, a TOML file (`--config FILE`), environment
variables `COLLOIDNAV_SET="section.key=value;..."`, then `--set section.key=value` flags.
`colloidnav config` prints the defaults as a commented TOML file.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from colloidnav.common.params import SENSOR_WIDTH

REPLAY_ADDRESS = "tcp://127.0.0.1:5555"
"""The replay server's default endpoint (its bind, and where actors and the learner go)."""
WEIGHTS_ADDRESS = "tcp://127.0.0.1:5556"
"""The learner's default weight broadcast endpoint (its bind, and where actors listen)."""


def opt(default: Any, doc: str) -> Any:
    """A config field whose one-line documentation travels with it."""
    if isinstance(default, list | dict):
        return field(default_factory=lambda: type(default)(default), metadata={"doc": doc})
    return field(default=default, metadata={"doc": doc})


@dataclass
class EnvConfig:
    physics: str = opt("default", "physics preset: 'default' (Dt = 4/3) or 'low-noise' (0.133)")
    max_episode_steps: int = opt(500, "control steps before an episode is truncated (50 tau)")
    sensor_width: int = opt(SENSOR_WIDTH, "W: body-frame image size in a")
    proxy: str = opt(
        "seen",
        "proxy target the network observes: 'seen' (towards the farthest point it can see of "
        "the first PROXY_RADIUS of the shortest way through what its own views showed it this "
        "episode, unseen cells free, as far as that way's length) or 'straight' (the "
        "paper's: PROXY_RADIUS along the straight line to the target)",
    )


@dataclass
class ActorConfig:
    num_envs: int = opt(32, "particles simulated by one actor process")
    epsilon: float = opt(0.4, "Ape-X base epsilon: eps_i = eps^(1 + alpha i / (N - 1))")
    epsilon_alpha: float = opt(7.0, "Ape-X exponent alpha of the epsilon ladder")
    ladder_size: int = opt(256, "N of the ladder: particles across all actors share it")
    maps: list = opt(
        ["FreeSpace", "Procedural", "TrainA", "TrainB"],
        "training maps: named maps or a family ('Procedural': a fresh map every few episodes); "
        "test maps are refused",
    )
    map_weights: list = opt([0.2, 0.5, 0.15, 0.15], "probability of each training map per episode")
    fresh_map_slots: int = opt(4, "maps of a family in use at a time in one actor")
    episodes_per_map: int = opt(8, "episodes a family's map serves before a fresh one replaces it")
    teacher: str = opt(
        "geodesic",
        "teacher that labels transitions and acts in a share of episodes: 'geodesic' (knows "
        "the map: ON within the cone about the geodesic descent), 'proxy' (knows what the "
        "particle has seen: ON within the cone towards the seen proxy target), or 'none' "
        "(the paper's method)",
    )
    teacher_beta: float = opt(0.5, "share of episodes acted by the teacher at the start")
    teacher_beta_env_steps: int = opt(
        1_500_000, "env steps (this actor) over which teacher_beta anneals linearly to 0"
    )
    curriculum_start: list = opt([5.0, 20.0], "start-target distance range (a) at the start")
    curriculum_end: list = opt([15.0, 60.0], "distance range once the curriculum is done")
    curriculum_env_steps: int = opt(100_000, "env steps (this actor) to go from start to end")
    chunk_size: int = opt(256, "transitions per message to the replay server")
    heartbeat_s: float = opt(5.0, "seconds between heartbeats to the replay server")
    shutdown_flush_s: float = opt(
        2.0, "seconds an actor waits on exit for the replay to acknowledge its last chunks"
    )


@dataclass
class ReplayConfig:
    capacity: int = opt(500_000, "transitions kept (FIFO eviction)")
    prioritized: bool = opt(True, "proportional prioritised sampling (else uniform)")
    priority_exponent: float = opt(0.6, "alpha of prioritised replay: P(i) ~ p_i^alpha")
    importance_exponent: float = opt(
        0.4, "beta of prioritised replay: importance weights w_i = (N P(i))^-beta / max w")
    her_k: float = opt(
        1.0, "hindsight 'future' ratio: k relabelled per original (relabelled goals carry no "
        "teacher label; the paper's method ran 4)"
    )
    n_step: int = opt(
        3, "n-step returns built at sample time, for own and relabelled goals (1 = the paper)"
    )
    min_size: int = opt(2_000, "transitions stored before any sample is served")
    samples_per_insert: float = opt(4.0, "target ratio of sampled to inserted transitions")
    ratio_tolerance: float = opt(
        200_000.0, "how far, in sampled transitions, the replay lets samples run ahead of or "
        "behind samples_per_insert before it holds inserts or samples back")
    snapshot_interval_s: float = opt(120.0, "seconds between snapshots to disk")
    wal: bool = opt(
        True,
        "write-ahead log in the snapshot folder: each chunk is logged and fsynced before it "
        "is acknowledged, so a kill -9 loses no acknowledged transition (false: up to "
        "snapshot_interval_s of them)",
    )
    wal_fsync_ms: float = opt(
        10.0, "longest an acknowledgement waits for the log's fsync while inserts keep "
        "arriving (chunks in between share one fsync); an idle server fsyncs at once"
    )
    wal_max_mb: float = opt(1024.0, "a write-ahead log this long triggers a snapshot")


@dataclass
class LearnerConfig:
    network: str = opt(
        "goal-overlay", "Q-network: 'goal-overlay' (strided convolutions over the image with "
        "the way to the goal drawn in as two more channels), 'strided' (the same convolutions, "
        "the goal as two inputs beside them) or 'paper' (the authors' network); the earlier "
        "names 'fast-ray' and 'fast' still work"
    )
    batch_size: int = opt(128, "transitions per update")
    lr: float = opt(3e-4, "Adam learning rate (the authors' code: 2.5e-4)")
    gamma: float = opt(0.99, "discount")
    grad_clip: float = opt(1.0, "gradient-norm clip")
    target_update_period: int = opt(100, "updates between hard target-network copies")
    target_tau: float = opt(0.005, "Polyak factor per update (0 = hard copies every period)")
    acting_tau: float = opt(
        0.001, "Polyak factor per update of the published (acting) weights; 0 = the online net"
    )
    publish_period: int = opt(20, "updates between weight broadcasts")
    weights_heartbeat_s: float = opt(
        2.0, "seconds without a broadcast after which the learner sends a heartbeat; actors "
        "and the evaluator reconnect after 3 such periods of silence"
    )
    checkpoint_interval_s: float = opt(60.0, "seconds between checkpoints")
    keep_checkpoints: int = opt(3, "newest checkpoints kept")
    prefetch: int = opt(4, "sample requests kept in flight")
    device: str = opt("cpu", "'cpu' or 'cuda'")
    bf16: bool = opt(
        True, "bf16 autocast on a CPU with AVX-512 or AMX; a CPU without them runs float32 "
        "(its bf16 kernels are about 5x slower)"
    )
    seed: int = opt(0, "seed of network initialisation")
    margin: float = opt(0.05, "m of DQfD's large-margin loss on teacher-labelled transitions")
    margin_weight: float = opt(
        1.0, "lambda of the large-margin loss; 0 = TD loss only (the paper's method)"
    )


@dataclass
class EvaluatorConfig:
    interval_s: float = opt(30.0, "seconds between evaluations")
    episodes: int = opt(64, "greedy episodes per map per evaluation")
    maps: list = opt(["FreeSpace", "Rectangles", "Reentrant", "Moon"], "evaluation maps")
    distance_range: list = opt([20.0, 40.0], "start-target distance range (a)")
    seed: int = opt(12345, "seed of the fixed evaluation tasks")


@dataclass
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    actor: ActorConfig = field(default_factory=ActorConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    evaluator: EvaluatorConfig = field(default_factory=EvaluatorConfig)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return dataclasses.asdict(self)


class ConfigError(ValueError):
    pass


def _coerce(section: str, key: str, current: Any, value: Any) -> Any:
    if isinstance(current, bool):
        if isinstance(value, str):
            return value.strip().lower() in ("1", "true", "yes", "on")
        return bool(value)
    if isinstance(current, list) and isinstance(value, str):
        # "a,b,c", with or without the brackets and quotes of a TOML/JSON list
        items = [v.strip().strip("'\"") for v in value.strip().strip("[]").split(",")]
        try:
            return [type(current[0])(v) if current else v for v in items if v]
        except ValueError:
            kind = type(current[0]).__name__
            raise ConfigError(
                f"{section}.{key}: cannot use {value!r} as a list of {kind} (e.g. 1,2,3)"
            ) from None
    try:
        return type(current)(value)
    except (TypeError, ValueError):
        kind = type(current).__name__
        raise ConfigError(f"{section}.{key}: cannot use {value!r} as {kind}") from None


RETIRED_AT = "474d3cd"
"""The last commit that still has the settings retired after they lost at the plateau
(docs/experiments.md has their results)."""

_LOST = f"it was measured, lost at the plateau and retired; reproduce on commit {RETIRED_AT}"
RETIRED: dict[tuple[str, str], tuple[Any, str]] = {
    ("actor", "n_step"): (1, "n-step returns are built by the replay at sample time "
                             "(replay.n_step)"),
    ("actor", "gamma"): (None, "the discount is learner.gamma"),
    ("actor", "teacher_cone"): ("free-space-mdp", f"the 'fixed' teacher cone: {_LOST}"),
    ("actor", "teacher_angle"): (None, f"the 'fixed' teacher cone: {_LOST}"),
    ("actor", "detour_fraction"): (0.0, f"detour task sampling: {_LOST}"),
    ("replay", "shaping"): (0.0, f"reward shaping: {_LOST}"),
    ("replay", "shaping_scale"): (None, f"reward shaping: {_LOST}"),
    ("replay", "shaping_geodesic"): (None, f"reward shaping: {_LOST}"),
    ("learner", "td_target"): ("double-dqn", f"advantage learning: {_LOST}"),
    ("learner", "advantage_alpha"): (0.0, f"advantage learning: {_LOST}"),
    ("learner", "loss"): ("mse", f"the Huber loss: {_LOST}"),
}
"""Keys that are gone -> (the one value still accepted and ignored, None: any; why), so the
config files that earlier runs saved still load, and any other value gets one line."""

RENAMED: dict[tuple[str, str], str] = {
    ("replay", "alpha"): "priority_exponent",
    ("replay", "beta"): "importance_exponent",
    ("replay", "error_buffer"): "ratio_tolerance",
}
"""Keys under an earlier name -> their name now; config files with the old name still load."""

RETIRED_NETWORKS = ("fast-ray-wide", "fast-ray-dueling", "fast-ray-dau", "fast-ray-hl",
                    "fast-ray-memory", "fast-ray-trail")
"""learner.network values that are gone (`retired_network_message`)."""


def retired_network_message(name: str) -> str | None:
    """The one line for a retired learner.network value, None for any other name."""
    if name not in RETIRED_NETWORKS:
        return None
    return (f"learner.network={name!r} is no longer a setting: {_LOST} (its network there: "
            "common/agent/experimental.py)")


def _retired(section: str, key: str, value: Any) -> bool:
    if (section, key) not in RETIRED:
        return False
    accepted, why = RETIRED[section, key]
    if accepted is not None and _coerce(section, key, accepted, value) != accepted:
        raise ConfigError(f"{section}.{key}={value!r} is no longer a setting: {why}")
    return True


def apply(config: Config, overrides: dict[str, dict[str, Any]]) -> Config:
    for section, values in overrides.items():
        if not hasattr(config, section) or not isinstance(values, dict):
            raise ConfigError(f"unknown config section [{section}]")
        target = getattr(config, section)
        for key, value in values.items():
            key = RENAMED.get((section, key), key)
            if _retired(section, key, value):
                continue
            if not hasattr(target, key):
                names = ", ".join(f.name for f in dataclasses.fields(target))
                raise ConfigError(f"unknown key {section}.{key}; [{section}] has: {names}")
            setattr(target, key, _coerce(section, key, getattr(target, key), value))
    return config


def parse_assignments(items: list[str]) -> dict[str, dict[str, Any]]:
    """`["learner.lr=1e-3", ...]` -> {"learner": {"lr": "1e-3"}}."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        if not item.strip():
            continue
        name, sep, value = item.partition("=")
        section, dot, key = name.strip().partition(".")
        if not sep or not dot:
            raise ConfigError(f"override {item!r} is not of the form section.key=value")
        out.setdefault(section, {})[key] = value.strip()
    return out


def validate_choices(config: Config) -> None:
    """Settings that name one of a fixed set of choices must name a known one."""
    from colloidnav.common.choices import (
        DEVICE_PATTERN,
        NETWORK_NAMES,
        PROXY_MODES,
        TEACHERS,
        canonical_network,
    )
    from colloidnav.common.params import PRESETS
    from colloidnav.common.sim.mapgen import MAP_FAMILIES, MAP_NAMES, check_training_maps

    def check(name: str, value: str, choices: tuple[str, ...] | list[str]) -> None:
        if value not in choices:
            raise ConfigError(f"{name}={value!r} is not one of: {', '.join(choices)}")

    retired = retired_network_message(config.learner.network)
    if retired:
        raise ConfigError(retired)
    config.learner.network = canonical_network(config.learner.network)
    check("learner.network", config.learner.network, NETWORK_NAMES)
    check("env.physics", config.env.physics, sorted(PRESETS))
    check("env.proxy", config.env.proxy, PROXY_MODES)
    check("actor.teacher", config.actor.teacher, TEACHERS)
    for section, names, known in (("actor", config.actor.maps, (*MAP_NAMES, *MAP_FAMILIES)),
                                  ("evaluator", config.evaluator.maps, MAP_NAMES)):
        for name in names:
            if name not in known and not Path(name).is_file():
                raise ConfigError(f"{section}.maps: {name!r} is neither a map file nor one of: "
                                  f"{', '.join(known)}")
    try:
        check_training_maps(list(config.actor.maps))
    except ValueError as e:
        raise ConfigError(f"actor.maps: {e}") from None
    if not DEVICE_PATTERN.fullmatch(config.learner.device):
        raise ConfigError(f"learner.device={config.learner.device!r} is not one of: cpu, "
                          "cuda, cuda:N, auto, mps")


def load_config(path: str | Path | None = None, sets: list[str] | None = None) -> Config:
    config = Config()
    if path is not None:
        try:
            with open(path, "rb") as f:
                apply(config, tomllib.load(f))
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{path}: not valid TOML: {e}") from None
        except FileNotFoundError:
            raise ConfigError(f"config file {path} does not exist") from None
    env_sets = [s for s in os.environ.get("COLLOIDNAV_SET", "").split(";") if s.strip()]
    apply(config, parse_assignments(env_sets))
    apply(config, parse_assignments(sets or []))
    validate_choices(config)
    if not config.learner.weights_heartbeat_s > 0:
        raise ConfigError("learner.weights_heartbeat_s must be > 0 seconds")
    return config


def config_field(key: str) -> tuple[type, str]:
    """The type and the one-line documentation of a "section.key" setting."""
    section, _, name = key.partition(".")
    for f in dataclasses.fields(getattr(Config(), section)):
        if f.name == name:
            return type(f.default), f.metadata["doc"]
    raise KeyError(key)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def to_toml(config: Config, with_docs: bool = True) -> str:
    lines: list[str] = []
    for section in dataclasses.fields(config):
        lines.append(f"[{section.name}]")
        values = getattr(config, section.name)
        for f in dataclasses.fields(values):
            if with_docs:
                lines.append(f"# {f.metadata.get('doc', '')}")
            lines.append(f"{f.name} = {_toml_value(getattr(values, f.name))}")
        lines.append("")
    return "\n".join(lines)


def save_config(config: Config, path: str | Path) -> None:
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(to_toml(config))
    os.replace(tmp, path)


def add_config_arguments(parser: Any) -> None:
    """`--config FILE` and repeatable `--set section.key=value` for any service."""
    parser.add_argument("--config", default=None, help="TOML config file")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one config value (repeatable), e.g. --set learner.lr=1e-3",
    )
