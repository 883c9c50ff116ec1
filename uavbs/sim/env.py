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
from uavbs.sim.fading import fading_db
from uavbs.sim.radio import (
    ChannelDraws,
    LargeScale,
    RadioParams,
    downlink_rates,
    evaluate_links,
    large_scale,
    los_elevation_threshold,
    uplink_snr_db,
)
from uavbs.sim.reference import height_for_radius
from uavbs.sim.streams import EnvStreams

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
    rss_hist: np.ndarray  # [B, n, K] float32 normalised RSS, newest last
    last_action: np.ndarray  # [B, 3] the executed (clipped) action
    inside: np.ndarray  # [B, K] bool: the user is in the cluster disk (then its walk is reflected at the rim)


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
        self._lo_col, self._hi_col = self._lo[:, None], self._hi[:, None]  # for [3, B] arrays
        self._center = np.array(c.cluster_center, dtype=float)
        self._angle_scale = np.array([[math.pi], [math.pi / 2]])  # action → (azimuth, polar) − offset
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (observation_size(c),), np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.streams = EnvStreams(num_envs, c.num_users, self.radio, c.user_speed * c.dt)
        k, n = c.num_users, c.history
        self.state = EnvState(
            np.zeros((num_envs, 3)), np.zeros((num_envs, k, 2)), np.zeros(num_envs, np.int64),
            np.zeros((num_envs, n, k), np.float32), np.zeros((num_envs, 3)), np.zeros((num_envs, k), bool),
        )  # fmt: skip
        self._r_both = np.empty((2, num_envs, k), np.float32)  # r of agent and heuristic links
        self._h_both = np.empty((2, num_envs, 1), np.float32)  # their heights
        # what is summed over the users, in one einsum: both rates, the uplink SNR in dB and linear
        self._per_user = np.empty((4, num_envs, k), np.float32)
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
        """Draw new users, UAV start and the first RSS for envs `ids`: the per-env draws
        loop (each env has its own generator), the link arithmetic runs once for all."""
        c, s, k, n = self.cfg, self.state, self.cfg.num_users, len(ids)
        # one uniform fill per env (the per-env calls are the loop's cost), shaped for all at
        # once: user radius and angle, LoS, the two Box–Muller halves, the two fading draws
        # ([7, K] per env), then the UAV start (3, used when `start` is random)
        draws = np.empty((n, 7 * k + 3))
        for j, i in enumerate(ids):
            self.streams.reset_rngs[i].random(out=draws[j])
        u = draws[:, : 7 * k].reshape(n, 7, k)
        if uav is not None:
            s.uav[ids] = uav[ids]
        elif c.start == "random":
            s.uav[ids] = self._lo + (self._hi - self._lo) * draws[:, 7 * k :]
        else:
            s.uav[ids] = c.start
        # users uniform in the disk: radius R·sqrt(U), angle 2πU
        rad, ang = c.cluster_radius * np.sqrt(u[:, 0]), 2 * math.pi * u[:, 1]
        drawn = self._center + np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1)
        s.users[ids] = drawn if users is None else users[ids]
        rel = s.users[ids] - self._center
        s.inside[ids] = np.einsum("ijk,ijk->ij", rel, rel) <= c.cluster_radius**2
        start = s.uav[ids]
        r = np.hypot(s.users[ids, :, 0] - start[:, 0:1], s.users[ids, :, 1] - start[:, 1:2])
        z = np.sqrt(-2.0 * np.log1p(-u[:, 3])) * np.cos(2 * math.pi * u[:, 4])  # Box–Muller
        tiny = np.finfo(np.float64).tiny  # an Exp(1) draw of exactly 0 would be a −inf dB fade
        up, down = (fading_db(np.maximum(-np.log1p(-x), tiny), c.nakagami_m) for x in (u[:, 5], u[:, 6]))
        channel = ChannelDraws(los_elevation_threshold(self.radio, u[:, 2]), z, *up, *down)
        links = evaluate_links(self.radio, start[:, 2:3], r, channel)
        s.t[ids] = 0
        s.rss_hist[ids] = ((links.snr_db - OBS_OFFSET_DB) / OBS_SCALE_DB)[:, None, :]
        s.last_action[ids] = 0.0

    # ------------------------------------------------------------------ step

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        # At the batch sizes that matter (B ~ 256, K = 10) a numpy call costs more than its
        # arithmetic, so the step is written for few calls: in-place updates, views, and
        # float32 buffers filled through `out=`.
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        c, s, radio = self.cfg, self.state, self.radio
        b, k = self.num_envs, c.num_users
        a = np.asarray(actions, dtype=np.float64).reshape(b, 3)
        if not math.isfinite(a.sum()) and not np.isfinite(a).all():  # the sum is one cheap call
            raise ValueError("actions: must be finite")
        # -- action: clip to [-1, 1], penalise the overshoot |a| − 1 (SPEC §3). In [3, B] rows:
        # numpy broadcasts over contiguous rows ~2× faster than over the columns of [B, 3].
        at = np.ascontiguousarray(a.T)
        ac = np.minimum(np.maximum(at, -1.0), 1.0)
        over = at - ac
        np.abs(over, out=over)
        speed_violation = over[0]
        angle_violation = over[1] + over[2]
        speed = ac[0] * (0.5 * (c.v_max - c.v_min)) + (c.v_min + 0.5 * (c.v_max - c.v_min))
        angles = ac[1:] * self._angle_scale + self._angle_scale  # azimuth [0, 2π], polar [0, π]
        sin, cos = np.sin(angles), np.cos(angles)
        move = np.empty((3, b))  # in turn: the unit velocity, the displacement, the unclipped
        # position, and after the clip into the area and the band, the overshoot in metres
        np.multiply(sin[1], cos[0], out=move[0])
        np.multiply(sin[1], sin[0], out=move[1])
        move[2] = cos[1]
        move *= speed * c.dt
        move += s.uav.T
        uav = np.minimum(np.maximum(move, self._lo_col), self._hi_col)  # [3, B]; the state keeps its .T
        s.uav = uav.T
        move -= uav
        np.abs(move, out=move)
        boundary_violation = np.add(move[0], move[1])
        boundary_violation += move[2]
        boundary_violation *= 1.0 / (c.v_max * c.dt)
        # -- users: a random step each, reflected back into the disk at its rim
        step = self.streams.step_draws()
        draws = step.channel
        rel_x = s.users[..., 0] - self._center[0]  # relative to the cluster centre
        rel_y = s.users[..., 1] - self._center[1]
        rel_x += step.user_dx
        rel_y += step.user_dy
        r2 = rel_x * rel_x
        r2 += rel_y * rel_y
        r_user = np.sqrt(r2)
        # radial mirror at the rim, r -> 2R - r, for the users that were inside and crossed it:
        # as a scale of every position (1 for the others), cheaper than indexing the few
        out = r_user > c.cluster_radius
        out &= s.inside
        mirror = 2 * c.cluster_radius - r_user
        np.maximum(mirror, 0.0, out=mirror)
        mirror /= np.maximum(r_user, 1e-300)
        mirror -= 1.0
        mirror *= out
        mirror += 1.0
        rel_x *= mirror
        rel_y *= mirror
        r_user *= mirror
        s.inside |= r_user <= c.cluster_radius
        np.add(rel_x, self._center[0], out=s.users[..., 0])
        np.add(rel_y, self._center[1], out=s.users[..., 1])
        # -- channel: agent (row 0) and heuristic (row 1) under the same draws, in float32;
        # the row axis leads, so the [B, K] draws broadcast over it at full speed
        r_both, h_both = self._r_both, self._h_both
        uav_x, uav_y = uav[0] - self._center[0], uav[1] - self._center[1]  # relative to the centre
        rel_x -= uav_x[:, None]
        rel_y -= uav_y[:, None]
        rel_x *= rel_x
        rel_y *= rel_y
        rel_x += rel_y
        np.sqrt(rel_x, out=r_both[0])
        r_both[1] = r_user
        h_both[0, :, 0] = uav[2]
        max_r = np.ascontiguousarray(r_user.T).max(0)  # a max down [K, B] columns: 3× faster than along rows of K
        height_for_radius(max_r, c.beamwidth, c.h_min, c.h_max, out=h_both[1, :, 0])
        ls = large_scale(radio, h_both, r_both, draws.los_elevation, draws.z_shadow)
        per_user = self._per_user
        rates = downlink_rates(radio, ls, draws.fade_down_db, draws.fade_down_los_delta_db, k, out=per_user[:2])
        agent = LargeScale(ls.los[0], ls.los_f[0], ls.db[0])
        # the heuristic needs no uplink
        snr_db = uplink_snr_db(radio, agent, draws.fade_up_db, draws.fade_up_los_delta_db, out=per_user[2])
        np.multiply(snr_db, np.float32(math.log(10) / 10), out=per_user[3])
        np.exp(per_user[3], out=per_user[3])  # the linear SNR: float32 holds ±380 dB
        # Sums over the K users: einsum's contiguous reduction is ~3× faster than `sum` on rows
        # this short, and (unlike a matmul) sums each row the same way whatever B is.
        sums = np.einsum("ijk->ij", per_user).astype(np.float64)  # [4, B]
        sum_rate, heur_sum_rate = sums[0], sums[1]
        rate = rates[0].copy()  # the buffer is rewritten next step
        # -- reward (SPEC §3)
        snr_lin_sum = sums[3]
        rss_term = sums[2] if c.rss_term == "db" else snr_lin_sum
        total = c.snr_weight * rss_term
        total += sum_rate
        delta_a = speed_violation + angle_violation
        delta_a += boundary_violation
        if c.reward == "r1":
            reward = np.where(delta_a > 0, c.r1_violation_scale * total - c.penalty_coef * delta_a, total)
        else:
            reward = total - c.penalty_coef * delta_a
        # -- bookkeeping, observation
        s.t += 1
        s.last_action = ac.T
        if c.history > 1:
            s.rss_hist[:, :-1] = s.rss_hist[:, 1:].copy()
        np.multiply(snr_db - np.float32(OBS_OFFSET_DB), np.float32(1 / OBS_SCALE_DB), out=s.rss_hist[:, -1])
        info: dict[str, Any] = {  # `uav` is a fresh array every step, so these views stay valid
            "x": uav[0], "y": uav[1], "h": uav[2],
            "speed": speed, "distance": np.hypot(uav_x, uav_y),
            "rss_dbm": snr_db.astype(np.float64) + radio.noise_dbm, "rate": rate, "sum_rate": sum_rate,
            "heuristic_sum_rate": heur_sum_rate, "delta_r": sum_rate / heur_sum_rate,
            "log_sum_snr": np.log10(snr_lin_sum), "speed_violation": speed_violation,
            "angle_violation": angle_violation, "boundary_violation": boundary_violation,
            "reward": reward, "los": agent.los,
        }  # fmt: skip
        obs = self._observe()
        terminated = np.zeros(b, bool)
        truncated = s.t >= c.max_steps
        if self._autoreset and truncated.any():
            info["final_obs"], info["_final_obs"] = obs, truncated.copy()
            s.uav = s.uav.copy()  # the reset writes into it; keep the info views on the final state
            self._reset_envs(np.flatnonzero(truncated), None, None)
            obs = self._observe()
        elif not self._autoreset and truncated.any():
            self._needs_reset = True
        return obs, reward, terminated, truncated, info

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
        if len(parts) == 1:
            return parts[0].copy()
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
