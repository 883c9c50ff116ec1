"""`uavbs bench …`: speed targets live here, measured as ratios within one run.

Timings on a shared machine are noisy, so every figure is the median of repeats, and
every target is a ratio against a baseline measured in the same process.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np


def _median_rate(fn: Callable[[], int], repeats: int) -> float:
    """Median of `repeats` runs of items-per-second, where `fn` returns its item count."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = fn()
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates)


def bench_env(batch_sizes: tuple[int, ...] = (1, 16, 256, 4096), loop_envs: int = 16,
              seconds: float = 1.0, repeats: int = 5) -> list[dict[str, float]]:  # fmt: skip
    """Env-steps/s of the batched env at each batch size and of a Python loop over single envs."""
    import torch

    from uavbs.env import UAVBSEnv, UAVBSVectorEnv

    torch.set_num_threads(1)
    rows = []
    for b in batch_sizes:
        env = UAVBSVectorEnv(b)
        env.reset(seed=0)
        actions = np.random.default_rng(0).uniform(-1, 1, (64, b, 3))
        t0 = time.perf_counter()
        env.step(actions[0])
        steps = max(4, int(seconds / max(time.perf_counter() - t0, 1e-6) / repeats))

        def run(env: UAVBSVectorEnv = env, steps: int = steps, b: int = b, actions: np.ndarray = actions) -> int:
            for i in range(steps):
                env.step(actions[i % 64])
            return steps * b

        rows.append({"mode": "vector", "batch": b, "steps_per_s": _median_rate(run, repeats)})
    singles = [UAVBSEnv() for _ in range(loop_envs)]
    for i, e in enumerate(singles):
        e.reset(seed=i)
    acts = np.random.default_rng(0).uniform(-1, 1, (64, loop_envs, 3))

    def loop(steps: int = 200) -> int:
        for t in range(steps):
            for i, e in enumerate(singles):
                if e.step(acts[t % 64, i])[3]:
                    e.reset()
        return steps * loop_envs

    rows.append({"mode": "loop of single envs", "batch": loop_envs, "steps_per_s": _median_rate(loop, repeats)})
    return rows


def print_env_table(rows: list[dict[str, float]]) -> None:
    loop = rows[-1]["steps_per_s"]
    print("| mode | batch | env-steps/s | × loop |")
    print("|---|---:|---:|---:|")
    for r in rows:
        print(f"| {r['mode']} | {r['batch']} | {r['steps_per_s']:,.0f} | {r['steps_per_s'] / loop:.1f} |")
    at256 = next((r["steps_per_s"] for r in rows if r["batch"] == 256 and r["mode"] == "vector"), None)
    if at256:
        print(f"\ntarget at B=256: ≥ 800,000 env-steps/s and ≥ 30× the loop; "
              f"measured {at256:,.0f} ({at256 / loop:.0f}×)")  # fmt: skip
