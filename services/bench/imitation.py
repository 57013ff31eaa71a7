"""`colloidnav bench imitation`: can the Q-network, reading only the agent's observation,
do what the MDP planner does?

DAgger (Ross, Gordon & Bagnell 2011) with the MDP as the expert. On known training maps the
MDP is solved for a few targets; the agent's network (the default `goal-overlay`, 30 a view, no
memory) is trained by cross-entropy to choose the MDP's action from the image and the body-
frame target alone. Round 0 follows the expert; each later round follows the network
(mixed with the expert, weight 0.5^round); every round takes 10% random actions, and the
expert labels every state visited. Then the network acts greedily like a trained agent: on
fresh starts for the same targets, and on the held-out test maps with the evaluation's
tasks, beside an optional DQN checkpoint.

This separates the two explanations of a held-out success near 80%: if imitation gets much
further with the same network and observation, the shortfall is in the Q-learning, not in
what a memoryless policy with this view can do. It is a diagnostic, not a training mode:
the agent the project trains still learns by DQN alone. The trained network is written as
a checkpoint that `colloidnav report --checkpoint` reads.

Costs: about 10 s per planned target on an 80 x 80 a map, and the labelled states stay in
memory (about 1 GB per million, 0.8 million with the defaults).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from colloidnav.common.agent.network import DEFAULT_NETWORK, build_network
from colloidnav.common.agent.policy import QNetworkPolicy, load_policy
from colloidnav.common.baselines.mdp import MDPPolicy, MDPResult, solve_map
from colloidnav.common.baselines.policies import Policy, run_episodes
from colloidnav.common.config import EnvConfig, EvaluatorConfig, LearnerConfig
from colloidnav.common.params import PhysicsParams
from colloidnav.common.sim.mapgen import get_map
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.tasks import sample_tasks

LOGIT_SCALE = 10.0
"""Q-outputs x this are the action logits: the head starts at the scale of Q (about 1)."""
DISTANCE = tuple(EvaluatorConfig().distance_range)
"""Start-target distances (a), those of the evaluation."""


@dataclass
class Settings:
    targets: int = 16
    starts: int = 40
    rounds: int = 4
    updates: int = 4000
    batch: int = 256
    lr: float = LearnerConfig().lr
    explore: float = 0.1
    """Share of random actions while collecting (states off the expert's path)."""
    collect_steps: int = 300
    eval_starts: int = 15
    eval_tasks: int = 300
    max_steps: int = EnvConfig().max_episode_steps
    mdp_bins: int = 16
    mdp_jump_samples: int = 4000
    mdp_resim_samples: int = 64
    network: str = DEFAULT_NETWORK
    seed: int = 0


class _Labelled:
    """Acts with the expert or the network (expert with probability beta), plus random
    actions; records every observation with the expert's action for it."""

    needs_image = True

    def __init__(self, expert: Policy, net_policy: QNetworkPolicy, beta: float,
                 explore: float, rng: np.random.Generator) -> None:
        self.expert, self.net_policy, self.beta, self.explore = expert, net_policy, beta, explore
        self.rng = rng
        self.sensor_width = net_policy.sensor_width
        self.images: list[np.ndarray] = []
        self.targets: list[np.ndarray] = []
        self.labels: list[np.ndarray] = []

    def __call__(
        self, observation: dict[str, np.ndarray], pose: np.ndarray, goal: np.ndarray
    ) -> np.ndarray:
        label = np.asarray(self.expert(observation, pose, goal), dtype=np.int64)
        self.images.append(observation["image"].copy())
        self.targets.append(observation["goal_offset"].copy())
        self.labels.append(label)
        n = len(label)
        act = label
        if self.beta < 1.0:
            act = np.where(self.rng.random(n) < self.beta, label, self.net_policy(observation))
        return np.where(self.rng.random(n) < self.explore, self.rng.integers(0, 2, n), act)


def _starts(obstacle_map: ObstacleMap, target: np.ndarray, n: int,
            rng: np.random.Generator) -> np.ndarray:
    cands = obstacle_map.sample_free(rng, 4000, margin=1.5)
    d = np.hypot(*(cands - target).T)
    xy = cands[(d >= DISTANCE[0]) & (d <= DISTANCE[1])][:n]
    return np.column_stack([xy, rng.uniform(0, 2 * np.pi, len(xy))])


Plans = list[tuple[ObstacleMap, MDPResult]]
"""(map, MDP plan for one target on it) pairs."""


def plan_targets(maps: list[ObstacleMap], s: Settings, params: PhysicsParams,
                 progress: Callable[[str], None] = print) -> Plans:
    rng = np.random.default_rng(s.seed)
    plans: Plans = []
    for m in maps:
        if m.unbounded or m.periodic:
            raise ValueError(f"{m.name}: the imitation plans on bounded maps only (the MDP "
                             "needs the map's edges); free space needs no teacher")
        for k in range(s.targets):
            target = m.sample_free(rng, 1, margin=1.5)[0]
            t0 = time.perf_counter()
            plans.append((m, solve_map(m, (float(target[0]), float(target[1])), params,
                                       bins=s.mdp_bins, seed=s.seed + k,
                                       jump_samples=s.mdp_jump_samples,
                                       resim_samples=s.mdp_resim_samples)))
            progress(f"imitation: {m.name}: planned target {k + 1}/{s.targets} "
                     f"({time.perf_counter() - t0:.1f} s)")
    return plans


def _on_planned_targets(plans: Plans, policy_for: Callable[[MDPResult], Policy], s: Settings,
                        params: PhysicsParams, seed: int) -> float:
    """Greedy success of policy_for(plan) from fresh starts to each planned target."""
    ok = []
    for k, (m, plan) in enumerate(plans):
        rng = np.random.default_rng(seed + k)
        starts = _starts(m, plan.target, s.eval_starts, rng)
        goals = np.repeat(plan.target[None], len(starts), axis=0)
        ok.append(run_episodes(policy_for(plan), m, starts, goals, params, rng,
                               max_steps=s.max_steps)["success"])
    return float(np.concatenate(ok).mean())


def _train(net: torch.nn.Module, opt: torch.optim.Optimizer, data: dict[str, np.ndarray],
           s: Settings, rng: np.random.Generator) -> float:
    net.train()
    losses = []
    for _ in range(s.updates):
        j = rng.integers(0, len(data["label"]), s.batch)
        q = net(torch.from_numpy(data["image"][j]), torch.from_numpy(data["target"][j]))
        loss = F.cross_entropy(q.float() * LOGIT_SCALE, torch.from_numpy(data["label"][j]))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    net.eval()
    return float(np.mean(losses[-200:]))


def imitate(maps: list[ObstacleMap], s: Settings, params: PhysicsParams | None = None,
            progress: Callable[[str], None] = print
            ) -> tuple[QNetworkPolicy, dict[str, Any], Plans]:
    """DAgger on `maps`; returns the network's policy, per-round results and the plans."""
    params = params or PhysicsParams()
    if s.rounds < 1:
        raise ValueError(f"rounds must be >= 1, not {s.rounds}")
    torch.manual_seed(s.seed)
    rng = np.random.default_rng(s.seed + 1)
    plans = plan_targets(maps, s, params, progress)
    net = build_network(s.network)
    policy = QNetworkPolicy(net, s.network, proxy="straight")
    opt = torch.optim.Adam(net.parameters(), lr=s.lr)
    parts: dict[str, list[np.ndarray]] = {"image": [], "target": [], "label": []}
    rounds = []
    for r in range(s.rounds):
        t0 = time.perf_counter()
        beta = 0.5**r
        for m, plan in plans:
            starts = _starts(m, plan.target, s.starts, rng)
            goals = np.repeat(plan.target[None], len(starts), axis=0)
            rec = _Labelled(MDPPolicy(plan), policy, beta, s.explore, rng)
            run_episodes(rec, m, starts, goals, params, rng, max_steps=s.collect_steps)
            parts["image"] += rec.images
            parts["target"] += rec.targets
            parts["label"] += rec.labels
        data = {k: np.concatenate(v) for k, v in parts.items()}
        parts = {k: [v] for k, v in data.items()}  # one copy of the states, not two
        loss = _train(net, opt, data, s, rng)
        j = rng.choice(len(data["label"]), min(5000, len(data["label"])), replace=False)
        agree = float((policy({"image": data["image"][j], "goal_offset": data["target"][j]})
                       == data["label"][j]).mean())
        success = _on_planned_targets(plans, lambda plan: policy, s, params, 10_000 + s.seed)
        rounds.append({"round": r, "expert_weight": beta, "states": len(data["label"]),
                       "expert_on_share": float(data["label"].mean()), "loss": loss,
                       "agreement": agree,
                       "success_planned_targets": success,
                       "seconds": time.perf_counter() - t0})
        progress(f"imitation: round {r + 1}/{s.rounds}: {len(data['label'])} labelled states, "
                 f"loss {loss:.3f}, {agree:.0%} the expert's choice, "
                 f"success on the planned targets {success:.1%} "
                 f"({time.perf_counter() - t0:.0f} s)")
    expert = _on_planned_targets(plans, MDPPolicy, s, params, 10_000 + s.seed)
    return policy, {"rounds": rounds, "mdp_success_planned_targets": expert}, plans


def success_on_maps(policy: Policy, names: list[str], s: Settings,
                    params: PhysicsParams) -> dict[str, float]:
    """The evaluation's greedy success: `eval_tasks` tasks 20-40 a on each map, fixed seed."""
    out = {}
    for name in names:
        m = get_map(name)
        rng = np.random.default_rng(5)
        starts, goals = sample_tasks(m, s.eval_tasks, rng, DISTANCE)
        res = run_episodes(policy, m, starts, goals, params, rng, max_steps=s.max_steps)
        out[name] = float(res["success"].mean())
    return out


def save_policy(policy: QNetworkPolicy, path: Path, updates: int) -> None:
    """A checkpoint in the learner's layout, so `load_policy` and the report read it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    config = {"network": policy.arch, "sensor_width": policy.sensor_width}
    payload = {"learner": {"online": policy.net.state_dict(), "config": config,
                           "updates": updates},
               "counters": {"weights_version": updates},
               "config": {"env": {"proxy": policy.proxy}}}
    torch.save(payload, path)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add = parser.add_argument
    add("--maps", default="TrainA,TrainB", help="known maps the MDP plans on (comma-separated)")
    add("--targets", type=int, default=Settings.targets, help="planned targets per map")
    add("--starts", type=int, default=Settings.starts, help="starts per target per round")
    add("--rounds", type=int, default=Settings.rounds, help="DAgger rounds (the first: expert)")
    add("--updates", type=int, default=Settings.updates, help="gradient steps per round")
    add("--eval-maps", default="FreeSpace,Rectangles,Reentrant,Moon",
      help="maps to score the imitation on (the training maps are added)")
    add("--checkpoint", default=None, help="a DQN run or checkpoint to score on the same tasks")
    add("--out", default="runs/bench-imitation", help="folder for results.json and checkpoint")
    add("--seed", type=int, default=0, help="seed of targets, starts and the network")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    s = Settings(targets=args.targets, starts=args.starts, rounds=args.rounds,
                 updates=args.updates, seed=args.seed)
    train_names = [n.strip() for n in args.maps.split(",") if n.strip()]
    eval_names = [n.strip() for n in args.eval_maps.split(",") if n.strip()]
    eval_names += [n for n in train_names if n not in eval_names]
    params = PhysicsParams()
    t0 = time.perf_counter()
    policy, result, plans = imitate([get_map(n) for n in train_names], s, params)
    out = Path(args.out)
    updates = s.rounds * s.updates
    save_policy(policy, out / "checkpoints" / f"ckpt-{updates:010d}.pt", updates)
    rows = {"imitation": success_on_maps(policy, eval_names, s, params)}
    if args.checkpoint:
        dqn = load_policy(args.checkpoint)
        rows["dqn"] = success_on_maps(dqn, eval_names, s, params)
        result["dqn_success_planned_targets"] = _on_planned_targets(
            plans, lambda plan: dqn, s, params, 10_000 + s.seed)
    result.update(maps=train_names, settings=vars(s), success=rows,
                  seconds=time.perf_counter() - t0, checkpoint=args.checkpoint)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(result, indent=1))

    print(f"\nimitation of the MDP on {', '.join(train_names)}: {s.targets} targets per map, "
          f"{s.rounds} rounds x {s.updates} updates, {result['seconds']:.0f} s")
    print(f"  on the planned targets, fresh starts: imitation "
          f"{result['rounds'][-1]['success_planned_targets']:.1%}, MDP "
          f"{result['mdp_success_planned_targets']:.1%}"
          + (f", DQN {result['dqn_success_planned_targets']:.1%}" if args.checkpoint else ""))
    print(f"  greedy success, {s.eval_tasks} tasks at {DISTANCE[0]:g}-{DISTANCE[1]:g} a per map:")
    labels = [Path(n).stem[:11] for n in eval_names]  # a map file: its name, not its path
    print("    " + "policy".ljust(10) + "".join(label.rjust(12) for label in labels))
    for who, res in rows.items():
        print("    " + who.ljust(10) + "".join(f"{100 * res[n]:11.1f}%" for n in eval_names))
    print(f"  network: {out / 'checkpoints'} (colloidnav report --checkpoint reads it)")
    if args.json:
        print(json.dumps(result))
    return 0
