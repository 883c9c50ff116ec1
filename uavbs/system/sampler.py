"""Acting only: a batch of envs, a CPU copy of the policy, one record batch per call.

`Sampler` is what a Ray rollout worker wraps; it is also used in-process (`LocalTrainer`,
benchmarks, tests). It never computes values or advantages: that is the learner's.
Episodes carry on across calls; the last row of each env in a batch is marked `cut`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pyarrow as pa
import torch

from uavbs import ENV_ID
from uavbs.config import EnvConfig, TrialConfig, TRPOConfig
from uavbs.learn.nets import GaussianPolicy, gaussian_log_prob, make_policy
from uavbs.system import schema


def make_vector_env(env_id: str, env_cfg: EnvConfig, num_envs: int) -> gym.vector.VectorEnv:
    """The natively batched uavbs env, or any registered Box-action env (sync, same-step reset)."""
    if env_id == ENV_ID:
        from uavbs.sim.env import UAVBSVectorEnv

        return UAVBSVectorEnv(num_envs, config=env_cfg)
    return gym.make_vec(
        env_id,
        num_envs=num_envs,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
    )


def env_dims(env: gym.vector.VectorEnv) -> tuple[int, int, int]:
    """(observation size, action size, the part of the observation the policy sees)."""
    obs_space, act_space = env.single_observation_space, env.single_action_space
    if not isinstance(act_space, gym.spaces.Box):
        raise ValueError(f"rollout.env_id: TRPO here needs a Box action space, got {act_space}")
    obs_dim = int(np.prod(obs_space.shape))
    return obs_dim, int(np.prod(act_space.shape)), getattr(env, "policy_observation_size", obs_dim)


def telemetry_values(info: dict[str, Any], name: str, num_envs: int | None = None) -> np.ndarray:
    """`info[name]` as float64 per env, NaN where it is missing: absent, or masked out by
    Gymnasium's `_name`. An env that a Gymnasium vector env reset inside this step has its step's
    info in `final_info` (masked by `_final_info`): it is read from there."""
    final = info.get("final_info")
    plain = name in info and f"_{name}" not in info
    if plain and not (isinstance(final, dict) and name in final) and np.ndim(info[name]) == 1:
        return np.array(info[name], np.float64)  # a native vector env's per-env array (a copy)
    n = num_envs or len(next((v for k, v in info.items() if k.startswith("_")), ()))
    values = np.full(n, np.nan)
    if name in info:
        values[:] = info[name]
        mask = info.get(f"_{name}")
        if mask is not None:
            values[~np.asarray(mask, bool)] = np.nan
    if isinstance(final, dict) and name in final:
        done = np.asarray(info["_final_info"], bool) & ~np.isnan(telemetry_values(final, name, n))
        values[done] = telemetry_values(final, name, n)[done]
    return values


def worker_seed(seed: int, worker: int, restarts: int = 0) -> int:
    """Independent seeds per worker and incarnation, derived from the trial seed: a worker that
    Ray restarted for the r-th time draws new streams, not a replay of the ones it produced."""
    entropy = [seed, worker, restarts] if restarts else [seed, worker]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


def episode_phases(cfg: TrialConfig) -> np.ndarray | None:
    """Each env's starting phase (slots into its first episode), over all the trial's envs, or None.

    A batch of s = N / E steps per env covers whole episodes when T divides s. Otherwise env g of
    E starts ⌊g·T/E⌋ slots in (its first episode is shorter), so that every batch holds every
    phase of the episode and no metric cycles with the batch's phase (needs E·s = N ≥ T)."""
    r = cfg.rollout
    envs = r.num_workers * r.num_envs_per_worker
    steps, T = cfg.trpo.batch_size // envs, cfg.env.max_steps
    if r.env_id != ENV_ID or steps % T == 0:
        return None
    return np.arange(envs, dtype=np.int64) * T // envs


class Sampler:
    """`num_envs` envs whose global ids are `env_offset … env_offset + num_envs − 1`; `phases`
    ([num_envs] slots) starts their first episodes part-way (`episode_phases`)."""

    def __init__(
        self,
        env_id: str,
        env_cfg: EnvConfig,
        trpo_cfg: TRPOConfig,
        num_envs: int,
        seed: int,
        env_offset: int = 0,
        phases: np.ndarray | None = None,
    ):
        self.env = make_vector_env(env_id, env_cfg, num_envs)
        self.obs_dim, self.act_dim, self.policy_dim = env_dims(self.env)
        self.policy = make_policy(self.obs_dim, self.act_dim, trpo_cfg, self.policy_dim)
        self.policy.requires_grad_(False)
        self.policy_state = self.policy.initial_state(num_envs)  # carried across steps and calls
        self.version = -1
        self.env_id, self.env_cfg = env_id, env_cfg
        self.num_envs, self.env_offset = num_envs, env_offset
        self.generator = torch.Generator().manual_seed(seed)
        self.partial = (
            np.asarray(phases if phases is not None else np.zeros(num_envs, np.int64)) > 0
        )
        options = {"elapsed_steps": phases} if self.partial.any() else None
        obs, _ = self.env.reset(seed=seed, options=options)
        self.obs = np.asarray(obs, np.float32).reshape(num_envs, -1)
        self.episode_ids = np.arange(num_envs, dtype=np.int64) + env_offset * 1_000_000
        self._next_episode = self.episode_ids + num_envs  # env i's episodes: i, i + B, i + 2B, …
        self.steps = np.zeros(
            num_envs, np.int32
        )  # the slot of each env's episode, as the env counts
        if phases is not None:
            self.steps[:] = phases
        self.returns = np.zeros(num_envs)
        self.env_steps = 0

    @classmethod
    def for_worker(cls, cfg: TrialConfig, worker: int, restarts: int = 0) -> Sampler:
        """Rollout worker `worker` of a trial, in its `restarts`-th incarnation: its share of the
        envs and its own seed."""
        e = cfg.rollout.num_envs_per_worker
        phases = episode_phases(cfg)
        return cls(
            cfg.rollout.env_id,
            cfg.env,
            cfg.trpo,
            e,
            seed=worker_seed(cfg.seed, worker, restarts),
            phases=None if phases is None else phases[worker * e : (worker + 1) * e],
            env_offset=worker * e,
        )

    def set_weights(self, state: dict[str, torch.Tensor], version: int) -> None:
        if version > self.version:
            self.policy.load_state_dict(state)
            self.version = version

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(sampled actions, their log-probabilities); moves the policy's state on one slot."""
        with torch.no_grad():
            mean, log_std, self.policy_state = self.policy.step(
                torch.from_numpy(obs), self.policy_state
            )
            a = mean + torch.exp(log_std) * torch.randn(mean.shape, generator=self.generator)
            return a.numpy(), gaussian_log_prob(mean, log_std, a).numpy()

    def sample(self, num_steps: int) -> pa.RecordBatch:
        """Step every env `num_steps` times; rows are time-major (t0 e0, t0 e1, …)."""
        b, T = self.num_envs, num_steps
        cols: dict[str, Any] = {
            schema.OBS: np.empty((T, b, self.obs_dim), np.float32),
            schema.ACTION: np.empty((T, b, self.act_dim), np.float32),
            schema.NEXT_OBS: np.empty((T, b, self.obs_dim), np.float32),
            schema.LOG_PROB: np.empty((T, b), np.float32),
            schema.REWARD: np.empty((T, b), np.float32),
            schema.TERMINATED: np.empty((T, b), bool),
            schema.TRUNCATED: np.empty((T, b), bool),
            schema.EPISODE_ID: np.empty((T, b), np.int64),
            schema.STEP: np.empty((T, b), np.int32),
            schema.EPISODE_RETURN: np.full((T, b), np.nan, np.float32),
        }
        h = self.policy.state_size
        states = np.empty((T, b, h), np.float32)
        tele: dict[str, np.ndarray] = {}
        for t in range(T):
            states[t] = self.policy_state.numpy()
            action, logp = self.act(self.obs)
            obs, reward, term, trunc, info = self.env.step(action)
            obs = np.asarray(obs, np.float32).reshape(b, -1)
            next_obs = obs
            if "final_obs" in info:
                next_obs = obs.copy()
                done = info["_final_obs"]
                next_obs[done] = np.stack(
                    [np.asarray(x, np.float32).reshape(-1) for x in info["final_obs"][done]]
                )
            cols[schema.OBS][t], cols[schema.ACTION][t], cols[schema.LOG_PROB][t] = (
                self.obs,
                action,
                logp,
            )
            cols[schema.REWARD][t], cols[schema.TERMINATED][t], cols[schema.TRUNCATED][t] = (
                reward,
                term,
                trunc,
            )
            cols[schema.NEXT_OBS][t], cols[schema.EPISODE_ID][t], cols[schema.STEP][t] = (
                next_obs,
                self.episode_ids,
                self.steps,
            )
            final = info.get("final_info", ())
            for name in schema.TELEMETRY:
                if name in info or name in final:
                    if name not in tele:
                        tele[name] = np.full((T, b), np.nan, np.float32)
                    tele[name][t] = telemetry_values(info, name, b)
            self.returns += reward
            self.steps += 1
            ended = term | trunc
            if ended.any():
                self.policy_state[torch.from_numpy(ended)] = 0.0  # a new episode, a fresh memory
                full = ended & ~self.partial  # a first episode started part-way has no return
                cols[schema.EPISODE_RETURN][t, full] = self.returns[full]
                self.partial[ended] = False
                self.returns[ended] = 0.0
                self.steps[ended] = 0
                self.episode_ids[ended] = self._next_episode[ended]
                self._next_episode[ended] += b
            self.obs = obs
        self.env_steps += T * b
        cut = np.zeros((T, b), bool)
        cut[-1] = True
        if h:
            cols[schema.POLICY_STATE] = states
        flat = {k: v.reshape(T * b, *v.shape[2:]) for k, v in {**cols, **tele}.items()}
        flat[schema.CUT] = cut.reshape(-1)
        flat[schema.ENV_INDEX] = np.tile(np.arange(b, dtype=np.int32) + self.env_offset, T)
        flat[schema.VERSION] = np.full(T * b, self.version, np.int32)
        return schema.to_record_batch(flat, self.obs_dim, self.act_dim, h)

    def state_dict(self) -> dict[str, Any]:
        """Everything to continue these streams exactly (uavbs envs); tensors and plain values."""
        t = torch.from_numpy
        sd: dict[str, Any] = {
            "obs": t(self.obs.copy()),
            "episode_ids": t(self.episode_ids.copy()),
            "next_episode": t(self._next_episode.copy()),
            "steps": t(self.steps.copy()),
            "returns": t(self.returns.copy()),
            "partial": t(self.partial.copy()),
            "generator": self.generator.get_state(),
            "policy_state": self.policy_state.clone(),
            "env_steps": self.env_steps,  # no weights version: a restored worker reloads the current weights
        }
        if hasattr(self.env, "state_dict"):
            sd["env"] = self.env.state_dict()
        return sd

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        """Restore; an env without `state_dict` (a generic gymnasium env) keeps its fresh reset."""
        self.obs, self.episode_ids = sd["obs"].numpy().copy(), sd["episode_ids"].numpy().copy()
        self._next_episode, self.steps = (
            sd["next_episode"].numpy().copy(),
            sd["steps"].numpy().copy(),
        )
        self.returns, self.env_steps = sd["returns"].numpy().copy(), int(sd["env_steps"])
        self.partial = (
            sd["partial"].numpy().copy() if "partial" in sd else np.zeros(self.num_envs, bool)
        )
        self.generator.set_state(sd["generator"])
        if "policy_state" in sd:
            self.policy_state = sd["policy_state"].clone()
        if "env" in sd and hasattr(self.env, "load_state_dict"):
            self.env.load_state_dict(sd["env"])
        elif "env" not in sd:
            self.returns[:] = 0.0  # episodes restart from the fresh reset

    def evaluate(self, episodes: int, seed: int) -> pa.RecordBatch:
        """`episodes` deterministic (mean-action) episodes in fresh envs seeded `seed …`,
        one row per step with the spec §4 scalars (the trajectories for plotting)."""
        env = make_vector_env(self.env_id, self.env_cfg, episodes)
        return run_episodes(env, seed, mean_actions(self.policy, episodes))


def mean_actions(policy: GaussianPolicy, num_envs: int) -> Callable[[np.ndarray], np.ndarray]:
    """The policy's deterministic (mean) actions for `run_episodes`' one episode per env, carrying
    a recurrent policy's state from slot to slot (from 0 at the reset)."""
    state = policy.initial_state(num_envs)

    def act(obs: np.ndarray) -> np.ndarray:
        nonlocal state
        with torch.no_grad():
            mean, _, state = policy.step(torch.from_numpy(obs), state)
        return mean.numpy()

    return act


def run_episodes(
    env: gym.vector.VectorEnv, seed: int, act: Callable[[np.ndarray], np.ndarray]
) -> pa.RecordBatch:
    """One episode in each of `env`'s envs, seeded `seed …`, actions from `act(obs)`: one row
    per step with the spec §4 scalars and the env's own (unshaped) reward. The env's draws do not
    depend on the actions, so any two policies run from the same seed meet the same users,
    shadowing and fading."""
    episodes = env.num_envs
    obs, _ = env.reset(seed=seed)
    obs = np.asarray(obs, np.float32).reshape(episodes, -1)
    rows: dict[str, list[np.ndarray]] = {name: [] for name in schema.EVAL_COLUMNS}
    alive = np.ones(episodes, bool)
    returns = np.zeros(episodes)
    t = 0
    while alive.any():
        obs, reward, term, trunc, info = env.step(act(obs))
        obs = np.asarray(obs, np.float32).reshape(episodes, -1)
        reward = schema.env_reward(np.asarray(reward), info.get("shaping"))  # not the shaped one
        returns += reward * alive
        idx = np.flatnonzero(alive)
        rows[schema.EVAL_EPISODE].append(idx)
        rows[schema.STEP].append(np.full(idx.size, t))
        rows[schema.REWARD].append(np.asarray(reward)[idx])
        for name in schema.TELEMETRY:
            rows[name].append(telemetry_values(info, name, episodes)[idx])
        alive &= ~(term | trunc)
        t += 1
    out = {k: np.concatenate(v) for k, v in rows.items()}
    out[schema.EVAL_RETURN] = returns[out[schema.EVAL_EPISODE]]
    return schema.eval_record_batch(out)
