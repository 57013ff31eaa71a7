"""`colloidnav bench learner`: Double-DQN updates/s and inference samples/s, per network.

One core (torch threads = 1; rates per CPU second), synthetic batches whose images hold
random disc-shaped obstacles. Rows: `paper` as the paper ran it (fp32), `paper_bf16` (the
same net with bf16 autocast and channels_last, for a fair comparison; float32 on a CPU
without AVX-512, where `bf16` in the JSON is false), `fast` and the
default network, each updated as training does (the [learner] defaults of
`common.config`). The last line is a JSON object with `--json`.

Beside the rates, each figure's FLOPs per call (torch's FLOP counter) and the GFLOP/s they
make, against the same core's dense-matmul peak (`colloidnav.services.bench.flops`): the
default network's update at the training batch (128) and its inference at the actors'
batches (32, 128), as fractions of that peak.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import sys
import time
from collections.abc import Callable

import numpy as np
import torch

from colloidnav.common.agent.network import DEFAULT_NETWORK, NETWORKS, greedy_actions
from colloidnav.common.agent.qnetwork import FAST_BF16
from colloidnav.common.choices import canonical_network
from colloidnav.common.config import LearnerConfig
from colloidnav.common.learning.dqn import DoubleDQN
from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.services.bench.flops import MATMUL_SIZE, count_flops, matmul_peak

UPDATE_BATCHES = (64, 128, 256)
INFERENCE_BATCHES = (32, 128, 256)


def blob_images(rng: np.random.Generator, n: int, width: int = SENSOR_WIDTH) -> np.ndarray:
    """uint8 (n, W, W) images with 0-5 obstacle discs of radius 2-6 pixels each."""
    coords = np.arange(width) + 0.5
    centres = rng.uniform(0, width, size=(n, 5, 2))
    radii = rng.uniform(2, 6, size=(n, 5))
    present = rng.random((n, 5)) < 0.6
    dy = coords[None, None, :, None] - centres[:, :, 1, None, None]
    dx = coords[None, None, None, :] - centres[:, :, 0, None, None]
    inside = (dx**2 + dy**2 <= radii[:, :, None, None] ** 2) & present[:, :, None, None]
    return inside.any(axis=1).astype(np.uint8)


def synthetic_batch(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    def offsets() -> np.ndarray:
        return rng.uniform(-SENSOR_WIDTH, SENSOR_WIDTH, size=(n, 2)).astype(np.float32)

    return {
        "ids": np.arange(n, dtype=np.uint64),
        "image": blob_images(rng, n),
        "goal_offset": offsets(),
        "action": rng.integers(0, 2, n).astype(np.int64),
        "reward": rng.normal(size=n).astype(np.float32),
        "next_image": blob_images(rng, n),
        "next_goal_offset": offsets(),
        "terminated": (rng.random(n) < 0.05).astype(np.float32),
        "n_steps": np.ones(n, dtype=np.int64),
        "weights": rng.uniform(0.5, 1.0, n).astype(np.float32),
    }


def rate(step: Callable[[], object], seconds: float, warmup: int = 2) -> float:
    """Calls per CPU second of this thread (after a few warm-up calls).

    CPU time, not wall time: on a shared box the process is descheduled at times, and
    what we want is the throughput of one core.
    """
    for _ in range(warmup):
        step()
    calls, start = 0, time.thread_time()
    while (elapsed := time.thread_time() - start) < seconds:
        step()
        calls += 1
    return calls / elapsed


def make_learner(variant: str) -> DoubleDQN:
    """The training run's learner (the [learner] defaults) with network `variant`; `paper`
    in fp32 as the paper ran it."""
    if variant == "paper_bf16":
        learner = DoubleDQN(config=LearnerConfig(network="paper", bf16=True))
        for net in (learner.online, learner.target_net):
            net.channels_last = True
            # Module.to accepts memory_format; torch's overloads for it leave it out.
            net.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        return learner
    return DoubleDQN(config=LearnerConfig(network=variant, bf16=variant != "paper"))


def workloads(variant: str, rng: np.random.Generator) -> dict[str, tuple[Callable, int]]:
    """figure name -> (one call, samples per call) for one network variant."""
    learner = make_learner(variant)
    work: dict[str, tuple[Callable, int]] = {}
    for batch_size in UPDATE_BATCHES:
        batches = itertools.cycle([synthetic_batch(rng, batch_size) for _ in range(4)])
        work[f"b{batch_size}"] = (lambda b=batches: learner.update(next(b)), batch_size)
    for batch_size in INFERENCE_BATCHES:
        obs = synthetic_batch(rng, batch_size)
        act = functools.partial(greedy_actions, learner.online, obs["image"],
                                obs["goal_offset"])
        work[f"inference_b{batch_size}"] = (act, batch_size)
    work["parameters"] = (lambda: None, sum(p.numel() for p in learner.online.parameters()))
    return work


def measure_all(variants: tuple[str, ...], seconds: float, rounds: int = 3) -> dict:
    """Interleave the variants over `rounds` and keep each figure's best round, so a burst
    of load from other processes does not decide a comparison."""
    rng = np.random.default_rng(0)
    work = {v: workloads(v, rng) for v in variants}
    flops = {v: {name: count_flops(call) for name, (call, _) in work[v].items()
                 if name != "parameters"} for v in variants}
    best: dict[str, dict[str, float]] = {v: {} for v in variants}
    for _ in range(rounds):
        for variant in variants:
            for name, (call, samples) in work[variant].items():
                if name == "parameters":
                    continue
                per_s = rate(call, seconds / rounds) * samples
                best[variant][name] = max(best[variant].get(name, 0.0), per_s)
    nets: dict[str, dict[str, float]] = {}
    for variant in variants:
        b = best[variant]
        figures = {}
        f = flops[variant]
        for size in UPDATE_BATCHES:
            figures[f"updates_per_s_b{size}"] = b[f"b{size}"] / size
            figures[f"samples_per_s_b{size}"] = b[f"b{size}"]
            figures[f"flops_per_update_b{size}"] = float(f[f"b{size}"])
            figures[f"gflops_per_s_b{size}"] = f[f"b{size}"] * b[f"b{size}"] / size / 1e9
        for size in INFERENCE_BATCHES:
            figures[f"inference_per_s_b{size}"] = b[f"inference_b{size}"]
            key = f"inference_b{size}"
            figures[f"flops_per_inference_b{size}"] = float(f[key])
            figures[f"gflops_per_s_inference_b{size}"] = f[key] * b[key] / size / 1e9
        # The headline figures: the paper's batch of 64, the actors' largest batch.
        figures["updates_per_s"] = figures["updates_per_s_b64"]
        figures["samples_per_s"] = figures["samples_per_s_b64"]
        figures["inference_per_s"] = figures["inference_per_s_b256"]
        figures["parameters"] = float(work[variant]["parameters"][1])
        nets[variant] = figures
    return nets


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--also", default="", metavar="NET[,NET...]",
        help="more networks to measure beside paper, paper_bf16, strided and the default "
        f"(any of {', '.join(sorted(NETWORKS))})",
    )


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    seconds = float(getattr(args, "seconds", 5.0))
    also = tuple(n for n in str(getattr(args, "also", "")).split(",") if n)
    also = tuple(canonical_network(n) for n in also)
    unknown = [n for n in also if n not in NETWORKS]
    if unknown:
        print(f"unknown network(s) {', '.join(unknown)}; choose from {', '.join(NETWORKS)}",
              file=sys.stderr)
        return 2
    # the default network, and plain `strided` beside it (what the goal overlay costs)
    nets = measure_all(
        ("paper", "paper_bf16", *dict.fromkeys(("strided", DEFAULT_NETWORK, *also))), seconds
    )
    for variant, figures in nets.items():
        print(
            f"{variant:11s} {figures['parameters']:>7,.0f} params  "
            f"update b64 {figures['updates_per_s_b64']:7.1f}/s "
            f"({figures['samples_per_s_b64']:8,.0f} samples/s)  "
            f"b256 {figures['samples_per_s_b256']:8,.0f} samples/s  "
            f"inference b32 {figures['inference_per_s_b32']:8,.0f}/s "
            f"b256 {figures['inference_per_s_b256']:8,.0f}/s",
            flush=True,
        )
    peak = matmul_peak(torch.float32, seconds / 3)
    peak_bf16 = matmul_peak(torch.bfloat16, seconds / 3) if FAST_BF16 else None
    fast, paper, paper_bf16 = nets[DEFAULT_NETWORK], nets["paper"], nets["paper_bf16"]
    results: dict[str, object] = {
        **nets,
        "default": DEFAULT_NETWORK,
        "speedup": fast["samples_per_s"] / paper["samples_per_s"],
        "speedup_vs_paper_bf16": fast["samples_per_s"] / paper_bf16["samples_per_s"],
        "inference_speedup": fast["inference_per_s"] / paper["inference_per_s"],
        "bf16": FAST_BF16,
        "matmul_peak_gflops": peak,
        "matmul_peak_gflops_bf16": peak_bf16,
        "matmul_size": MATMUL_SIZE,
        "peak_fraction_update_b128": fast["gflops_per_s_b128"] / peak,
        "peak_fraction_inference_b32": fast["gflops_per_s_inference_b32"] / peak,
        "peak_fraction_inference_b128": fast["gflops_per_s_inference_b128"] / peak,
        "threads": torch.get_num_threads(),
        "clock": "thread CPU time, best of 3 interleaved rounds",
    }
    print(
        f"{DEFAULT_NETWORK} vs paper: {results['speedup']:.1f}x learner samples/s at batch 64 "
        f"({results['speedup_vs_paper_bf16']:.1f}x vs paper_bf16), "
        f"{results['inference_speedup']:.1f}x inference at batch 256"
        + ("" if FAST_BF16 else "; bf16 off on this CPU (no AVX-512): every row is float32")
    )
    print(
        f"{DEFAULT_NETWORK}: {fast['flops_per_update_b128'] / 1e9:.3f} GFLOP per update of 128 "
        f"at {fast['gflops_per_s_b128']:.1f} GFLOP/s, {results['peak_fraction_update_b128']:.0%}"
        f" of this core's {peak:.1f} GFLOP/s float32 matmul peak ({MATMUL_SIZE}^2"
        + (f"; bf16 {peak_bf16:.1f}" if peak_bf16 else "") + "); inference "
        f"{fast['flops_per_inference_b32'] / 32 / 1e6:.2f} MFLOP per sample, "
        f"{results['peak_fraction_inference_b32']:.0%} of peak at batch 32, "
        f"{results['peak_fraction_inference_b128']:.0%} at 128"
    )
    if getattr(args, "json", False):
        print(json.dumps(results))
    return 0
