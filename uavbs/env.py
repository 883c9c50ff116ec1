"""The UAV-BS decision problem of SPEC §1, §3, §4 as a natively batched Gymnasium env.

`UAVBSVectorEnv` keeps the state of all envs as arrays with a leading env axis and steps
them with array operations only (like Gymnasium's `CartPoleVectorEnv`); the frozen
parameters (`EnvConfig`, `RadioParams`) are kept apart from the mutable `EnvState`, as
gymnax does. Autoreset is SAME_STEP: a truncated env is reset inside `step`, its last
real observation returned in `info["final_obs"]` (masked by `info["_final_obs"]`), so a
learner can bootstrap the time limit. The episode ends only by the time limit `T`:
`terminated` is always False, `truncated` is True at step T.

`UAVBSEnv` is the single-env face of the same code (a vector env of one, no autoreset).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from uavbs.config import EnvConfig, env_config
from uavbs.radio import RadioParams, draw_channel, evaluate_links
from uavbs.reference import heuristic_height
from uavbs.streams import EnvStreams

OBS_OFFSET_DB, OBS_SCALE_DB = 100.0, 30.0  # observation = (snr_db − 100) / 30, order one

# Telemetry keys of `info` (SPEC §4); per-user ones carry a trailing K axis.
TELEMETRY_SCALARS = (
    "x", "y", "h", "speed", "distance", "sum_rate", "heuristic_sum_rate", "delta_r",
    "log_sum_snr", "speed_violation", "angle_violation", "boundary_violation", "reward",
)  # fmt: skip
TELEMETRY_PER_USER = ("rss_dbm", "rate", "los")


@dataclass
class EnvState:
    """Everything that changes; one row per env."""

    uav: np.ndarray  # [B, 3] x, y, h (m)
    users: np.ndarray  # [B, K, 2] (m)
    t: np.ndarray  # [B] slots elapsed in the episode
    rss_hist: np.ndarray  # [B, n, K] normalised RSS, newest last
    last_action: np.ndarray  # [B, 3] the executed (clipped) action


def observation_size(cfg: EnvConfig) -> int:
    n, k = cfg.history, cfg.num_users
    return n * k + (3 if n > 1 else 0) + (3 if cfg.observe_position else 0)


class UAVBSVectorEnv(VectorEnv):
    """`num_envs` UAV-BS envs stepped at once; keyword arguments are `EnvConfig` fields."""

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, *, _autoreset: bool = True, **kwargs: Any):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs: must be a positive integer (got {num_envs!r})")
        self.cfg: EnvConfig = kwargs.pop("config", None) or env_config(**kwargs)
        self.radio = RadioParams.from_config(self.cfg)
        self.num_envs = num_envs
        self._autoreset = _autoreset
        c = self.cfg
        self._lo = np.array([-c.area_half_width, -c.area_half_width, c.h_min])
        self._hi = np.array([c.area_half_width, c.area_half_width, c.h_max])
        self._center = np.array(c.cluster_center, dtype=float)
        self._lobe_tan = math.tan(math.pi / 2 - c.beamwidth / 2)
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (observation_size(c),), np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.streams = EnvStreams(num_envs, c.num_users, c.nakagami_m)
        k, n = c.num_users, c.history
        self.state = EnvState(
            np.zeros((num_envs, 3)), np.zeros((num_envs, k, 2)), np.zeros(num_envs, np.int64),
            np.zeros((num_envs, n, k)), np.zeros((num_envs, 3)),
        )  # fmt: skip
        self._needs_reset = True

    # ------------------------------------------------------------------ reset

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all envs (or those in `options["reset_mask"]`).

        `seed`: an int seeds env i with `seed + i` (Gymnasium's convention), a list gives
        one seed per env. `options`: `uav_position` ([3] or [B, 3]) and `user_positions`
        ([K, 2] or [B, K, 2]) place the UAV and the users exactly.
        """
        b = self.num_envs
        options = dict(options or {})
        unknown = set(options) - {"uav_position", "user_positions", "reset_mask"}
        if unknown:
            raise ValueError(f"reset options: unknown {sorted(unknown)}; valid: "
                             "uav_position, user_positions, reset_mask")  # fmt: skip
        mask = np.ones(b, bool) if options.get("reset_mask") is None else np.asarray(options["reset_mask"], bool)
        if mask.shape != (b,):
            raise ValueError(f"reset options: reset_mask must have shape ({b},), got {mask.shape}")
        ids = np.flatnonzero(mask)
        if seed is not None:
            seeds = [seed + i for i in range(b)] if isinstance(seed, int) else list(seed)
            if len(seeds) != b:
                raise ValueError(f"seed: expected an int or {b} seeds, got {len(seeds)}")
            self.streams.seed(ids.tolist(), [seeds[i] for i in ids])
        uav = self._option("uav_position", options.get("uav_position"), (3,))
        users = self._option("user_positions", options.get("user_positions"), (self.cfg.num_users, 2))
        self._reset_envs(ids, uav, users)
        self._needs_reset = False
        return self._observe(), {}

    def _option(self, name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray | None:
        if value is None:
            return None
        arr = np.asarray(value, dtype=float)
        if arr.shape == shape:
            arr = np.broadcast_to(arr, (self.num_envs, *shape))
        if arr.shape != (self.num_envs, *shape):
            raise ValueError(
                f"reset options: {name} must have shape {shape} or {(self.num_envs, *shape)}, got {np.shape(value)}"
            )
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"reset options: {name} must be finite")
        lo, hi = (self._lo, self._hi) if name == "uav_position" else (self._lo[:2], self._hi[:2])
        if np.any(arr < lo) or np.any(arr > hi):
            raise ValueError(f"reset options: {name} lies outside the search area / altitude band")
        return arr

    def _reset_envs(self, ids: np.ndarray, uav: np.ndarray | None, users: np.ndarray | None) -> None:
        """Draw new users, UAV start and the first RSS for envs `ids` (a loop, but only at resets)."""
        c, s, k = self.cfg, self.state, self.cfg.num_users
        rss_norm = np.empty((len(ids), k))
        for j, i in enumerate(ids):
            rng = self.streams.reset_rngs[i]
            # users uniform in the disk: radius R·sqrt(U), angle 2πU
            rad = c.cluster_radius * np.sqrt(rng.random(k))
            ang = 2 * math.pi * rng.random(k)
            drawn = self._center + np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1)
            s.users[i] = drawn if users is None else users[i]
            if uav is not None:
                start = uav[i]
            elif c.start == "random":
                start = self._lo + (self._hi - self._lo) * rng.random(3)
            else:
                start = np.asarray(c.start, dtype=float)
            s.uav[i] = start
            r = np.hypot(s.users[i, :, 0] - start[0], s.users[i, :, 1] - start[1])
            links = evaluate_links(self.radio, start[2], r, draw_channel(rng, (k,), c.nakagami_m))
            rss_norm[j] = (links.snr_db - OBS_OFFSET_DB) / OBS_SCALE_DB
        s.t[ids] = 0
        s.rss_hist[ids] = rss_norm[:, None, :]
        s.last_action[ids] = 0.0

    # ------------------------------------------------------------------ step

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        c, s, radio = self.cfg, self.state, self.radio
        b = self.num_envs
        a = np.asarray(actions, dtype=np.float64).reshape(b, 3)
        if not np.all(np.isfinite(a)):
            raise ValueError("actions: must be finite")
        # -- action: clip to [-1, 1], penalise the overshoot (SPEC §3)
        over = np.maximum(np.abs(a) - 1.0, 0.0)
        speed_violation = over[:, 0]
        angle_violation = over[:, 1] + over[:, 2]
        ac = np.clip(a, -1.0, 1.0)
        speed = c.v_min + 0.5 * (ac[:, 0] + 1.0) * (c.v_max - c.v_min)
        azimuth = (ac[:, 1] + 1.0) * math.pi  # [0, 2π]
        polar = 0.5 * (ac[:, 2] + 1.0) * math.pi  # [0, π]
        sin_p = np.sin(polar)
        vel = np.stack([sin_p * np.cos(azimuth), sin_p * np.sin(azimuth), np.cos(polar)], -1)
        moved = s.uav + (speed * c.dt)[:, None] * vel
        s.uav = np.clip(moved, self._lo, self._hi)
        boundary_violation = np.abs(moved - s.uav).sum(-1) / (c.v_max * c.dt)
        # -- users: random heading and speed, reflected back into the disk at its rim
        heading, user_speed, draws = self.streams.step_draws()
        ang = heading * (2 * math.pi)
        dist = user_speed * (c.user_speed * c.dt)
        rel_x = s.users[..., 0] - self._center[0]
        rel_y = s.users[..., 1] - self._center[1]
        inside_before = rel_x * rel_x + rel_y * rel_y <= c.cluster_radius**2
        rel_x = rel_x + dist * np.cos(ang)
        rel_y = rel_y + dist * np.sin(ang)
        user_r = np.sqrt(rel_x * rel_x + rel_y * rel_y)  # to the centre: the heuristic's r
        out = inside_before & (user_r > c.cluster_radius)
        if out.any():  # radial mirror at the rim: r -> 2R - r
            new_r = np.where(out, np.maximum(2 * c.cluster_radius - user_r, 0.0), user_r)
            scale = new_r / np.maximum(user_r, 1e-12)
            rel_x, rel_y, user_r = rel_x * scale, rel_y * scale, new_r
        s.users = np.stack([rel_x + self._center[0], rel_y + self._center[1]], -1)
        # -- channel: agent (row 0) and heuristic (row 1) under the same draws, in float32
        ax = rel_x - (s.uav[:, 0:1] - self._center[0])
        ay = rel_y - (s.uav[:, 1:2] - self._center[1])
        agent_r = np.sqrt(ax * ax + ay * ay)
        h_heur = heuristic_height(user_r, c.beamwidth, c.h_min, c.h_max)
        h_both = np.stack([s.uav[:, 2], h_heur], 1).astype(np.float32)[..., None]  # [B, 2, 1]
        r_both = np.stack([agent_r, user_r], 1).astype(np.float32)  # [B, 2, K]
        shared = type(draws)(*(x[:, None, :] for x in draws))
        links = evaluate_links(radio, h_both, r_both, shared)
        rate, snr_db = links.rate[:, 0], links.snr_db[:, 0]
        sum_rate = rate.sum(-1, dtype=np.float64)
        heur_sum_rate = links.rate[:, 1].sum(-1, dtype=np.float64)
        # -- reward (SPEC §3)
        snr_lin = 10.0 ** (snr_db.astype(np.float64) / 10.0)  # from dB: no float32 underflow
        rss_term = snr_db.sum(-1, dtype=np.float64) if c.rss_term == "db" else snr_lin.sum(-1)
        total = sum_rate + c.snr_weight * rss_term
        delta_a = speed_violation + angle_violation + boundary_violation
        if c.reward == "r1":
            reward = np.where(delta_a > 0, c.r1_violation_scale * total - c.penalty_coef * delta_a, total)
        else:
            reward = total - c.penalty_coef * delta_a
        # -- bookkeeping, observation
        s.t += 1
        s.last_action = ac
        if c.history > 1:
            s.rss_hist[:, :-1] = s.rss_hist[:, 1:].copy()
        s.rss_hist[:, -1] = (snr_db - OBS_OFFSET_DB) / OBS_SCALE_DB
        info: dict[str, Any] = {
            "x": s.uav[:, 0].copy(), "y": s.uav[:, 1].copy(), "h": s.uav[:, 2].copy(),
            "speed": speed, "distance": np.hypot(*(s.uav[:, :2] - self._center).T),
            "rss_dbm": snr_db.astype(np.float64) + radio.noise_dbm, "rate": rate, "sum_rate": sum_rate,
            "heuristic_sum_rate": heur_sum_rate, "delta_r": sum_rate / heur_sum_rate,
            "log_sum_snr": np.log10(snr_lin.sum(-1)), "speed_violation": speed_violation,
            "angle_violation": angle_violation, "boundary_violation": boundary_violation,
            "reward": reward, "los": links.los[:, 0],
        }  # fmt: skip
        obs = self._observe()
        terminated = np.zeros(b, bool)
        truncated = s.t >= c.max_steps
        if self._autoreset and truncated.any():
            info["final_obs"], info["_final_obs"] = obs.copy(), truncated.copy()
            self._reset_envs(np.flatnonzero(truncated), None, None)
            obs = self._observe()
        elif not self._autoreset and truncated.any():
            self._needs_reset = True
        return obs, reward.astype(np.float64), terminated, truncated, info

    def state_dict(self) -> dict[str, Any]:
        """The mutable state and the random streams, as tensors and plain values (for
        `torch.load(weights_only=True)`); the frozen config is not part of it."""
        import torch

        st = {k: torch.from_numpy(np.array(v)) for k, v in vars(self.state).items()}
        return {"state": st, "streams": self.streams.state_dict(), "needs_reset": self._needs_reset}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        for k, v in sd["state"].items():
            setattr(self.state, k, v.numpy().copy())
        self.streams.load_state_dict(sd["streams"])
        self._needs_reset = bool(sd["needs_reset"])

    def _observe(self) -> np.ndarray:
        c, s = self.cfg, self.state
        parts = [s.rss_hist.reshape(self.num_envs, -1)]
        if c.history > 1:
            parts.append(s.last_action)
        if c.observe_position:
            parts.append(2.0 * (s.uav - self._lo) / (self._hi - self._lo) - 1.0)
        return np.concatenate(parts, axis=1).astype(np.float32)


class UAVBSEnv(gym.Env):
    """One UAV-BS env: the vector env's code path with `num_envs = 1`, no autoreset."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, **kwargs: Any):
        self._vec = UAVBSVectorEnv(1, _autoreset=False, **kwargs)
        self.cfg = self._vec.cfg
        self.observation_space = self._vec.single_observation_space
        self.action_space = self._vec.single_action_space

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, _ = self._vec.reset(seed=None if seed is None else [seed], options=options)
        return obs[0], {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self._vec.step(np.asarray(action)[None])
        single = {key: value[0] for key, value in info.items()}
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), single
