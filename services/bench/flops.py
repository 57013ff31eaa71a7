"""How far the learner's update and the actors' inference are from what one core can do:
the FLOPs of one call, counted by torch's FLOP counter (`torch.utils.flop_counter`), and the
same core's peak from a dense matmul, in float32 and, where the CPU's bf16 kernels are fast,
in bf16 (`colloidnav bench learner` reports both and their ratio).

The counter sees torch's operators (convolutions, matmuls, their backward passes); the goal
overlay of `goal-overlay`, drawn by numba on the CPU, and elementwise work count as zero, so the
achieved GFLOP/s is that of the network's dense arithmetic.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

MATMUL_SIZE = 1024


def count_flops(call: Callable[[], object]) -> int:
    """The FLOPs torch's counter sees during one `call()`."""
    with FlopCounterMode(display=False) as counter:
        call()
    return int(counter.get_total_flops())


def matmul_peak(dtype: torch.dtype = torch.float32, seconds: float = 1.0,
                size: int = MATMUL_SIZE) -> float:
    """GFLOP/s of a dense size x size matmul on this thread (CPU time, best of 3 rounds)."""
    a = torch.randn(size, size).to(dtype)
    b = torch.randn(size, size).to(dtype)
    out = torch.empty(size, size, dtype=dtype)
    torch.mm(a, b, out=out)  # warm-up
    best = 0.0
    for _ in range(3):
        calls, start = 0, time.thread_time()
        while (elapsed := time.thread_time() - start) < seconds / 3:
            torch.mm(a, b, out=out)
            calls += 1
        best = max(best, 2 * size**3 * calls / elapsed / 1e9)
    return best
