"""One trial on Ray (spec §6): rollout-worker actors, a learner actor, one weight object per
iteration, and a driver loop that survives dead or hung workers.

Data path: each worker returns one Arrow record batch; the driver passes the batches'
object references straight to the learner (so the data goes worker → learner, never
through the driver); the learner `ray.put`s its new weights once and that single
reference goes to every worker. The driver only sees small metric dicts.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pyarrow as pa
import ray
import torch
from ray.exceptions import ActorUnavailableError, GetTimeoutError, RayActorError, RayTaskError

from uavbs.config import TrialConfig
from uavbs.learn.trpo import TRPOLearner
from uavbs.system import schema
from uavbs.system.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from uavbs.system.local_trial import (
    NonFiniteGuard,
    iteration_row,
    learner_aux_columns,
    split_batch,
)
from uavbs.system.sampler import Sampler, worker_seed

# A restarted worker has this long at least to answer (a new process importing torch on a busy
# machine), however short `rollout.sample_timeout_s` is
RESTART_TIMEOUT_S = 120.0


class RolloutWorker:
    """Acts only: a batch of envs and a CPU policy copy (wrapped by `ray.remote` on use)."""

    def __init__(self, cfg_json: str, worker_index: int):
        torch.set_num_threads(1)
        self.cfg = TrialConfig.model_validate_json(cfg_json)
        self.index = worker_index
        self.boot_id = uuid.uuid4().hex  # new in every process Ray starts for this actor
        self.restarts = 0
        self.sampler = Sampler.for_worker(self.cfg, worker_index)

    def boot(self) -> str:
        return self.boot_id

    def reseed(self, restarts: int) -> str:
        """After the driver saw this process replace a dead one: fresh envs on the streams of
        (seed, worker, restarts). Returns the boot id the driver expects from now on."""
        self.restarts = restarts
        self.sampler = Sampler.for_worker(self.cfg, self.index, restarts)
        return self.boot_id

    def stream_seed(self) -> int:
        return worker_seed(self.cfg.seed, self.index, self.restarts)

    def dims(self) -> tuple[int, int, int]:
        return self.sampler.obs_dim, self.sampler.act_dim, self.sampler.policy_dim

    def belief_profile(self) -> str:
        """The digest of the belief filter's RSS profile this worker's envs use ('' without one)."""
        belief = getattr(self.sampler.env, "belief", None)
        return belief.profile.digest() if belief is not None else ""

    def pid(self) -> int:
        return os.getpid()

    def node_id(self) -> str:
        return ray.get_runtime_context().get_node_id()

    def sample(
        self, weights: dict[str, torch.Tensor], version: int, num_steps: int
    ) -> tuple[pa.RecordBatch, str]:
        """(the record batch, this process's boot id): called with `num_returns=2`, so the
        driver reads the id and the batch goes on to the learner."""
        self.sampler.set_weights(weights, version)
        return self.sampler.sample(num_steps), self.boot_id

    def evaluate(
        self, weights: dict[str, torch.Tensor], version: int, episodes: int, seed: int
    ) -> pa.RecordBatch:
        self.sampler.set_weights(weights, version)
        return self.sampler.evaluate(episodes, seed)

    def state_dict(self) -> dict[str, Any]:
        return {**self.sampler.state_dict(), "restarts": self.restarts}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.sampler.load_state_dict(sd)
        self.restarts = int(sd.get("restarts", 0))


class LearnerActor:
    """Holds both nets and the optimiser; turns record batches into a TRPO update. Built in two
    steps, so that its process starts (and imports torch) while the workers start: the nets'
    sizes come from a worker's env (`build`)."""

    def __init__(self, cfg_json: str):
        torch.set_num_threads(1)
        self.cfg = TrialConfig.model_validate_json(cfg_json)

    def build(self, obs_dim: int, act_dim: int, policy_dim: int) -> str:
        """The nets for these input and output sizes; returns the node it runs on."""
        cfg = self.cfg
        self.learner = TRPOLearner(
            obs_dim, act_dim, cfg.trpo, cfg.seed, policy_dim, learner_aux_columns(cfg)
        )
        self._weights_ref: list[ray.ObjectRef] = [ray.put(self.learner.policy_state())]
        return self.node_id()

    def node_id(self) -> str:
        return ray.get_runtime_context().get_node_id()

    def weights(self) -> tuple[int, list[ray.ObjectRef]]:
        """(version, [the one object every worker reads]); the ref is nested so it is not resolved."""
        return self.learner.version, self._weights_ref

    def update(self, *batches: pa.RecordBatch) -> tuple[dict[str, Any], dict[str, Any], float]:
        """(batch means, TRPO stats, seconds to publish the new weights)."""
        means = schema.batch_means(list(batches))
        stats = self.learner.update(schema.to_batch(list(batches))).as_dict()
        t0 = time.perf_counter()
        if stats["accepted"]:
            self._weights_ref = [ray.put(self.learner.policy_state())]
        return means, stats, time.perf_counter() - t0

    def state_dict(self) -> dict[str, Any]:
        return self.learner.state_dict()

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.learner.load_state_dict(sd)
        self._weights_ref = [ray.put(self.learner.policy_state())]


@dataclass
class TrialCallbacks:
    """What the driver hands out: a metrics row per iteration, evaluation batches, checkpoints."""

    on_row: Callable[[dict[str, Any]], None] = lambda row: None
    on_eval: Callable[[int, pa.RecordBatch], None] = lambda it, b: None
    on_checkpoint: Callable[[int, str], None] = lambda it, path: None


@dataclass
class _Slot:
    actor: Any
    boot_id: str = ""  # of the worker process the driver last saw
    node_id: str = ""  # the Ray node it runs on
    restarts: int = 0
    events: list[str] = field(default_factory=list)


class RayTrial:
    """The driver of one trial: sample → update → broadcast, with worker fault handling.

    `worker_cls` exists so tests can inject faults with a subclass of `RolloutWorker`.
    """

    def __init__(
        self,
        cfg: TrialConfig,
        checkpoint_dir: str | None = None,
        resume_from: str | None = None,
        worker_cls: type[RolloutWorker] = RolloutWorker,
    ):
        self.cfg = cfg
        self.checkpoint_dir = checkpoint_dir
        cfg_json = cfg.model_dump_json()
        n = cfg.rollout.num_workers
        remote_worker = ray.remote(
            num_cpus=cfg.rollout.worker_cpus,
            max_restarts=cfg.rollout.max_worker_restarts,
            max_task_retries=0,
        )(worker_cls)
        self.slots = [_Slot(remote_worker.remote(cfg_json, w)) for w in range(n)]
        remote_learner = ray.remote(num_cpus=cfg.rollout.learner_actor_cpus)(LearnerActor)
        self.learner = remote_learner.remote(cfg_json)  # starts beside the workers
        try:
            for slot, boot, node in zip(
                self.slots,
                ray.get([s.actor.boot.remote() for s in self.slots]),
                ray.get([s.actor.node_id.remote() for s in self.slots]),
                strict=True,
            ):
                slot.boot_id, slot.node_id = boot, node
            dims = ray.get(self.slots[0].actor.dims.remote())  # observation, action, policy input
            self.learner_node = ray.get(self.learner.build.remote(*dims))
        except BaseException:
            self.shutdown()  # a worker that cannot start leaves no learner behind
            raise
        self.steps = split_batch(cfg.trpo.batch_size, n, cfg.rollout.num_envs_per_worker)
        self.iteration = 0
        self.env_steps = 0
        self.guard = NonFiniteGuard(cfg.trpo.max_nonfinite_updates)
        if resume_from:
            try:
                self._restore(resume_from)
            except BaseException:
                self.shutdown()  # no actors left behind by a refused checkpoint
                raise

    # ------------------------------------------------------------------ faults

    def _sample_all(self, weights_ref: ray.ObjectRef, version: int) -> list[ray.ObjectRef]:
        """Every worker's batch of this iteration. A worker that dies or passes the timeout is
        killed, restarted by Ray (its `max_restarts`) and asked again; one that Ray restarted
        since the last call (its boot id changed) is reseeded and asked again. Returns ready refs."""
        timeout = self.cfg.rollout.sample_timeout_s

        def call(i: int) -> tuple[ray.ObjectRef, ray.ObjectRef]:
            sample = self.slots[i].actor.sample.options(num_returns=2)
            return tuple(sample.remote(weights_ref, version, self.steps[i]))

        calls = {i: call(i) for i in range(len(self.slots))}
        done: dict[int, ray.ObjectRef] = {}
        while len(done) < len(calls):
            pending = {i: c for i, c in calls.items() if i not in done}
            boots = [boot for _, boot in pending.values()]
            ready, _ = ray.wait(boots, num_returns=len(boots), timeout=timeout)
            for i, (batch_ref, boot_ref) in pending.items():
                reason = self._sample_failure(i, boot_ref, ready)
                if reason is None:
                    done[i] = batch_ref
                    continue
                self._restarted(i, reason, "sampling")
                calls[i] = call(i)
        return [done[i] for i in range(len(self.slots))]

    def _sample_failure(self, i: int, boot_ref: ray.ObjectRef, ready: list) -> str | None:
        """Why worker i's sample cannot be used (None: it can); kills a worker that timed out."""
        if boot_ref not in ready:
            ray.kill(self.slots[i].actor, no_restart=False)
            return f"timed out after {self.cfg.rollout.sample_timeout_s:g}s"
        try:
            boot = ray.get(boot_ref, timeout=0)  # raises if the task failed
        except (RayActorError, RayTaskError, GetTimeoutError) as err:
            return f"died ({type(err).__name__})"
        if boot != self.slots[i].boot_id:
            return "had been restarted by Ray since its last call (its process died)"
        return None

    def _restarted(self, i: int, reason: str, what: str) -> None:
        """Count and record worker i's restart, wait for it and reseed it for its new incarnation."""
        slot = self.slots[i]
        slot.restarts += 1
        if slot.restarts > self.cfg.rollout.max_worker_restarts:
            raise RuntimeError(f"worker {i} failed {slot.restarts} times during {what}: {reason}")
        self._await_restart(i, max(self.cfg.rollout.sample_timeout_s, RESTART_TIMEOUT_S))
        slot.boot_id = ray.get(slot.actor.reseed.remote(slot.restarts))
        slot.node_id = ray.get(slot.actor.node_id.remote())  # Ray may have moved it
        slot.events.append(
            f"iteration {self.iteration + 1}: worker {i} {reason} during {what}; restarted "
            f"(incarnation {slot.restarts}, new streams)"
        )

    def _await_restart(self, i: int, timeout: float) -> None:
        """Block until Ray has brought worker i back (it answers), so one failure is one restart."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                ray.get(
                    self.slots[i].actor.pid.remote(), timeout=max(1.0, deadline - time.monotonic())
                )
                return
            except (ActorUnavailableError, GetTimeoutError) as err:  # still restarting
                if time.monotonic() > deadline:
                    raise RuntimeError(
                        f"worker {i} did not come back within {timeout:g}s of its restart"
                    ) from err
                time.sleep(0.2)

    # ------------------------------------------------------------------ loop

    def step(self, callbacks: TrialCallbacks | None = None) -> dict[str, Any]:
        cb = callbacks or TrialCallbacks()
        t0 = time.perf_counter()
        version, (weights_ref,) = ray.get(self.learner.weights.remote())
        batch_refs = self._sample_all(weights_ref, version)
        t1 = time.perf_counter()
        means, stats, t_publish = ray.get(self.learner.update.remote(*batch_refs))
        t2 = time.perf_counter()
        self.iteration += 1
        self.env_steps += sum(self.steps) * self.cfg.rollout.num_envs_per_worker
        events = [e for s in self.slots for e in s.events]
        for s in self.slots:
            s.events.clear()
        times = {"sample": t1 - t0, "update": t2 - t1, "broadcast": t_publish, "iteration": t2 - t0}
        row = iteration_row(self.iteration, means, stats, self.env_steps, times)
        row["events"] = "; ".join(events)
        row["worker_restarts"] = sum(s.restarts for s in self.slots)
        row["learner_node"] = self.learner_node  # Ray node ids (`ray.nodes()`), as they ran
        row["worker_nodes"] = ",".join(s.node_id for s in self.slots)
        cb.on_row(row)
        self.guard.observe(row)
        ev = self.cfg.evaluation
        last = self.iteration == self.cfg.trpo.iterations
        if last or (ev.eval_every and self.iteration % ev.eval_every == 0):
            cb.on_eval(self.iteration, self.evaluate())
        if self.checkpoint_dir and (
            last or self.iteration % self.cfg.checkpoint.checkpoint_every == 0
        ):
            cb.on_checkpoint(self.iteration, self.save(self.checkpoint_dir))
        return row

    def run(self, callbacks: TrialCallbacks | None = None) -> list[dict[str, Any]]:
        rows = []
        while self.iteration < self.cfg.trpo.iterations:
            rows.append(self.step(callbacks))
        return rows

    def evaluate(self) -> pa.RecordBatch:
        ev = self.cfg.evaluation
        version, (weights_ref,) = ray.get(self.learner.weights.remote())
        slot = self.slots[0]
        while True:  # a worker that dies is restarted and asked again (`_restarted` bounds it)
            try:
                return ray.get(
                    slot.actor.evaluate.remote(weights_ref, version, ev.episodes, ev.seed)
                )
            except RayActorError as err:
                self._restarted(0, f"died ({type(err).__name__})", "evaluation")

    # ------------------------------------------------------------------ checkpoints

    def save(self, directory: str) -> str:
        state = {
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "learner": ray.get(self.learner.state_dict.remote()),
            "workers": ray.get([s.actor.state_dict.remote() for s in self.slots]),
            "config": self.cfg.model_dump_json(),
            "belief_profile": self._belief_profile(),
        }
        return save_checkpoint(directory, self.iteration, state)

    def _belief_profile(self) -> str:
        if not hasattr(self, "_profile_digest"):  # asked once: every worker's world is the same
            self._profile_digest = ray.get(self.slots[0].actor.belief_profile.remote())
        return self._profile_digest

    def _restore(self, path: str) -> None:
        state = load_checkpoint(path, expect_workers=len(self.slots))
        self.iteration, self.env_steps = int(state["iteration"]), int(state["env_steps"])
        try:
            ray.get(self.learner.load_state_dict.remote(state["learner"]))
            ray.get(
                [
                    s.actor.load_state_dict.remote(w)
                    for s, w in zip(self.slots, state["workers"], strict=True)
                ]
            )
        except ray.exceptions.RayTaskError as err:  # a state the actors refuse: say which file
            if not isinstance(err.cause, ValueError | KeyError):
                raise
            raise CheckpointError(f"{path}: cannot be restored: {err.cause}") from None
        for slot, worker in zip(self.slots, state["workers"], strict=True):
            slot.restarts = int(worker.get("restarts", 0))

    def shutdown(self) -> None:
        for s in self.slots:
            ray.kill(s.actor)
        ray.kill(self.learner)
