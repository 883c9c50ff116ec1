"""The trial loop without Ray: sample → update → load weights, one metrics row per iteration.

Used by the benchmarks (as the baseline Ray must not slow down) and by tests. The Ray trial
(`uavbs.system.ray_trial`) runs the same `Sampler` and `TRPOLearner`.
"""

from __future__ import annotations

import time
from typing import Any

from uavbs.config import TrialConfig
from uavbs.learn.trpo import TRPOLearner
from uavbs.sim.env import privileged_columns
from uavbs.system import schema
from uavbs.system.sampler import Sampler


def split_batch(batch_size: int, num_workers: int, envs_per_worker: int) -> list[int]:
    """Steps per env for each worker; Σ steps·envs == `batch_size` exactly (the config
    validation guarantees that it divides)."""
    steps, rest = divmod(batch_size, num_workers * envs_per_worker)
    assert rest == 0 and steps > 0, "TrialConfig validates that the batch splits exactly"
    return [steps] * num_workers


def iteration_row(
    iteration: int,
    means: dict[str, float],
    stats: dict[str, Any],
    env_steps: int,
    times: dict[str, float],
) -> dict[str, Any]:
    """One metrics row: batch means (spec §4), `trpo_*` stats and `time_*` seconds."""
    row: dict[str, Any] = {"iteration": iteration, "env_steps": env_steps}
    row.update(means)
    row.update({f"trpo_{k}": v for k, v in stats.items()})
    row.update({f"time_{k}": v for k, v in times.items()})
    return row


class NonFiniteUpdateError(RuntimeError):
    """A trial whose updates kept meeting NaN or infinite numbers: it fails instead of running all
    its iterations without learning (and ending as if it had finished)."""


class NonFiniteGuard:
    """Counts consecutive updates rejected for non-finite numbers (`trpo_nonfinite` in a metrics
    row) and raises `NonFiniteUpdateError` at `limit` of them (0: never)."""

    def __init__(self, limit: int):
        self.limit = limit
        self.streak: list[tuple[int, str]] = []  # (iteration, reason) of the current run

    def observe(self, row: dict[str, Any]) -> None:
        if not row.get("trpo_nonfinite"):
            self.streak = []
            return
        self.streak.append((row["iteration"], row["trpo_rejected_reason"]))
        if self.limit and len(self.streak) >= self.limit:
            (first, reason), last = self.streak[0], self.streak[-1][0]
            raise NonFiniteUpdateError(
                f"iterations {first}-{last}: {len(self.streak)} consecutive updates rejected for "
                f"non-finite numbers (trpo.max_nonfinite_updates {self.limit}); the first, at "
                f"iteration {first}: {reason}"
            )


def learner_aux_columns(cfg: TrialConfig) -> tuple[int, int] | None:
    """Where the auxiliary phase's labels are in the observation (`trpo.aux_epochs`), else None."""
    return privileged_columns(cfg.env) if cfg.trpo.aux_epochs else None


class LocalTrainer:
    """One trial in this process: `rollout.num_workers` samplers stepped one after another."""

    def __init__(self, cfg: TrialConfig):
        self.cfg = cfg  # torch's threads are the calling process's (the benchmarks set them)
        n, e = cfg.rollout.num_workers, cfg.rollout.num_envs_per_worker
        self.samplers = [Sampler.for_worker(cfg, w) for w in range(n)]
        s0 = self.samplers[0]
        self.learner = TRPOLearner(
            s0.obs_dim, s0.act_dim, cfg.trpo, cfg.seed, s0.policy_dim, learner_aux_columns(cfg)
        )
        self.steps = split_batch(cfg.trpo.batch_size, n, e)
        self.iteration = 0
        self.env_steps = 0
        self.guard = NonFiniteGuard(cfg.trpo.max_nonfinite_updates)
        for s in self.samplers:
            s.set_weights(self.learner.policy_state(), self.learner.version)

    def iterate(self) -> dict[str, Any]:
        t0 = time.perf_counter()
        batches = [s.sample(k) for s, k in zip(self.samplers, self.steps, strict=True)]
        t1 = time.perf_counter()
        stats = self.learner.update(schema.to_batch(batches)).as_dict()
        t2 = time.perf_counter()
        if stats["accepted"]:  # as the learner actor: a new version only for a new policy
            state = self.learner.policy_state()
            for s in self.samplers:
                s.set_weights(state, self.learner.version)
        t3 = time.perf_counter()
        self.iteration += 1
        self.env_steps += sum(self.steps) * self.cfg.rollout.num_envs_per_worker  # as RayTrial
        env_steps = self.env_steps
        times = {"sample": t1 - t0, "update": t2 - t1, "broadcast": t3 - t2, "iteration": t3 - t0}
        row = iteration_row(self.iteration, schema.batch_means(batches), stats, env_steps, times)
        self.guard.observe(row)
        return row
