"""`uavbs bench env`: env steps per second, vector env against a loop of single envs.

Timings on a shared machine are noisy, so every figure is the median of repeats, and every
target is a ratio against a baseline measured in the same process. The other benchmarks:
`bench_trpo` (TRPO iterations against sb3-contrib), `bench_trial` (Ray against in-process, a
grid in parallel) and `bench_learning` (learning curves).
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


def bench_env(
    batch_sizes: tuple[int, ...] = (1, 16, 256, 4096), loop_envs: int = 16, repeats: int = 5
) -> list[dict[str, float]]:
    """Env-steps/s of the batched env at each batch size and of a Python loop over single envs.

    Every repeat runs one whole episode (T steps) after a warm-up of T/2, so each env resets
    once inside it and the random blocks are refilled at their real rate: shorter windows
    can miss both and flatter the number.
    """
    import torch

    torch.set_num_threads(1)
    rows = [_bench_vector_env(b, repeats) for b in batch_sizes]
    rows.append(_bench_env_loop(loop_envs, repeats))
    return rows


def _bench_vector_env(b: int, repeats: int) -> dict[str, float]:
    from uavbs.sim.env import UAVBSVectorEnv
    from uavbs.sim.streams import EnvStreams

    env = UAVBSVectorEnv(b)
    env.reset(seed=0)
    steps = env.cfg.max_steps
    actions = np.random.default_rng(0).uniform(-1, 1, (64, b, 3))
    for i in range(steps // 2):
        env.step(actions[i % 64])

    def run() -> int:
        for i in range(steps):
            env.step(actions[i % 64])
        return steps * b

    # the random inputs alone (a separate stream object of the same shape, the same calls)
    streams = EnvStreams(b, env.cfg.num_users, env.radio, env.cfg.user_speed * env.cfg.dt)

    def draws() -> int:
        for _ in range(steps):
            streams.step_draws()
        return steps

    rate, draw_rate = _median_rate(run, repeats), _median_rate(draws, repeats)
    return {
        "mode": "vector",
        "batch": b,
        "steps_per_s": rate,
        "step_us": 1e6 * b / rate,
        "draws_us": 1e6 / draw_rate,
    }


def _bench_env_loop(loop_envs: int, repeats: int) -> dict[str, float]:
    from uavbs.sim.env import UAVBSEnv

    singles = [UAVBSEnv() for _ in range(loop_envs)]
    for i, e in enumerate(singles):
        e.reset(seed=i)
    acts = np.random.default_rng(0).uniform(-1, 1, (64, loop_envs, 3))
    steps = singles[0].cfg.max_steps

    def loop() -> int:
        for t in range(steps):
            for i, e in enumerate(singles):
                if e.step(acts[t % 64, i])[3]:
                    e.reset()
        return steps * loop_envs

    return {
        "mode": "loop of single envs",
        "batch": loop_envs,
        "steps_per_s": _median_rate(loop, repeats),
    }


def print_env_table(rows: list[dict[str, float]]) -> None:
    loop = rows[-1]["steps_per_s"]
    print("| mode | batch | env-steps/s | × loop | µs per step | of which random inputs |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        parts = f"{r['step_us']:,.0f} | {r['draws_us']:,.0f}" if "step_us" in r else "— | —"
        print(
            f"| {r['mode']} | {r['batch']} | {r['steps_per_s']:,.0f} | {r['steps_per_s'] / loop:.1f} | {parts} |"
        )
    at256 = next(
        (r["steps_per_s"] for r in rows if r["batch"] == 256 and r["mode"] == "vector"), None
    )
    if at256:
        print(
            f"\ntarget at B=256: ≥ 800,000 env-steps/s and ≥ 30× the loop; "
            f"measured {at256:,.0f} ({at256 / loop:.0f}×)"
        )
