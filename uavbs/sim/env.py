"""The UAV-BS decision problem of spec §1, §3, §4 as a natively batched Gymnasium env.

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
from typing import Any, ClassVar, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from uavbs.config import EnvConfig, env_config
from uavbs.sim.actions import (
    MAPS,
    RADIAL_ROWS,
    add_residual,
    clip_squash,
    radial_squash,
    toward,
    velocity_to_commanded,
)
from uavbs.sim.belief import BeliefFilter
from uavbs.sim.fading import fading_db
from uavbs.sim.radio import (
    OBS_OFFSET_DB,
    OBS_SCALE_DB,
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
from uavbs.sim.reward import distance_shaping, slot_reward
from uavbs.sim.streams import EnvStreams
from uavbs.sim.users import UserOffsets, move_users, users_in_disk

# Telemetry keys of `info` (spec §4); per-user ones carry a trailing K axis.
TELEMETRY_SCALARS = (
    "x",
    "y",
    "h",
    "speed",
    "distance",
    "sum_rate",
    "heuristic_sum_rate",
    "delta_r",
    "log_sum_snr",
    "speed_violation",
    "angle_violation",
    "boundary_violation",
    "reward",
    "shaping",
    "cluster_x",  # the episode's cluster centre (m): it may change every episode
    "cluster_y",
)
TELEMETRY_PER_USER = ("rss_dbm", "rate", "los")


@dataclass
class EnvState:
    """Everything that changes; one row per env."""

    uav: np.ndarray  # [B, 3] x, y, h (m)
    users: np.ndarray  # [B, K, 2] (m)
    t: np.ndarray  # [B] slots elapsed in the episode
    rss_hist: np.ndarray  # [B, n, K] float32 normalised RSS, newest last
    last_action: np.ndarray  # [B, 3] the executed (clipped) action
    inside: (
        np.ndarray
    )  # [B, K] bool: the user is in the cluster disk (then its walk is reflected at the rim)
    center: np.ndarray  # [B, 2] the episode's cluster centre (m)
    wall: (
        np.ndarray
    )  # [B, 2] int8: the last move was stopped by the geofence at x, y's +1 or −1 side
    origin: np.ndarray  # [B, 2] where the episode started (m): odometry is relative to it


class Flight(NamedTuple):
    """The UAV's move in one slot, [B] or [3, B]."""

    uav: np.ndarray  # [3, B] x, y, h after the move (m), a fresh array
    executed: np.ndarray  # [3, B] the action after the clip into [-1, 1]
    speed: np.ndarray  # the executed speed (m/s)
    speed_violation: np.ndarray  # |a_0| − 1 where positive
    angle_violation: np.ndarray  # the same, summed over the two angles
    boundary_violation: np.ndarray  # the clip into the area and the band, in units of v_max·Δt
    wall: np.ndarray  # [2, B] int8: +1 / −1 where the clip stopped x or y at the high / low side


class Slot(NamedTuple):
    """One slot's links of the agent, and the heuristic's sum-rate under the same draws."""

    rate: np.ndarray  # [B, K] bit/s/Hz
    snr_db: np.ndarray  # [B, K] uplink 10·log10(rss/σ²); a view, valid until the next step
    los: np.ndarray  # [B, K] bool
    sum_rate: np.ndarray  # [B]
    heuristic_sum_rate: np.ndarray
    snr_db_sum: np.ndarray  # Σ_k snr_db
    snr_sum: np.ndarray  # Σ_k rss/σ², linear


def policy_observation_size(cfg: EnvConfig) -> int:
    """What the policy sees: the RSS history, the last action (n > 1), the belief filter's
    summary (3; its mode: 2; the heading to the mode: 2), the odometry (5) and the position
    (each if observed)."""
    n, k = cfg.history, cfg.num_users
    return (
        n * k
        + 3 * ((n > 1) + cfg.observe_belief + cfg.observe_position)
        + 2 * (cfg.belief_mode + cfg.belief_heading)
        + 5 * cfg.observe_odometry
    )


def privileged_columns(cfg: EnvConfig) -> tuple[int, int]:
    """Where the observation's normalised position (x, y, h: 3 columns) and cluster centre
    (2 columns) start, as `_observe` lays them out; valid when both are observed."""
    position = policy_observation_size(cfg) - 3 * cfg.observe_position
    return position, position + 3


def observation_size(cfg: EnvConfig) -> int:
    """The policy's part, then for the critic only the position (`critic_position`) and the
    cluster centre (`critic_center`)."""
    return policy_observation_size(cfg) + 3 * cfg.critic_position + 2 * cfg.critic_center


class UAVBSVectorEnv(VectorEnv):
    """`num_envs` UAV-BS envs stepped at once; keyword arguments are `EnvConfig` fields."""

    metadata: ClassVar[dict[str, Any]] = {
        "autoreset_mode": AutoresetMode.SAME_STEP,
        "render_modes": [],
    }

    def __init__(self, num_envs: int = 1, *, _autoreset: bool = True, **kwargs: Any):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs: must be a positive integer (got {num_envs!r})")
        base = kwargs.pop("config", None)  # an EnvConfig; keyword fields override it
        self.cfg: EnvConfig = (
            env_config(**{**base.model_dump(), **kwargs})
            if base and kwargs
            else base or env_config(**kwargs)
        )
        self.radio = RadioParams.from_config(self.cfg)
        self.num_envs = num_envs
        self._autoreset = _autoreset
        cfg = self.cfg
        self._lo = np.array([-cfg.area_half_width, -cfg.area_half_width, cfg.h_min])
        self._hi = np.array([cfg.area_half_width, cfg.area_half_width, cfg.h_max])
        self._lo_col, self._hi_col = self._lo[:, None], self._hi[:, None]  # for [3, B] arrays
        self._map_action = MAPS[cfg.action_map]  # the action map, chosen once
        self._centers = np.array(cfg.cluster_centers(), dtype=float).reshape(-1, 2)
        self.policy_observation_size = policy_observation_size(cfg)
        self.single_observation_space = gym.spaces.Box(
            -np.inf, np.inf, (observation_size(cfg),), np.float32
        )
        bound = np.inf if cfg.squash != "none" else 1.0  # a squash takes any raw action
        self.single_action_space = gym.spaces.Box(-bound, bound, (3,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.streams = EnvStreams(num_envs, cfg.num_users, self.radio, cfg.user_speed * cfg.dt)
        k, n = cfg.num_users, cfg.history
        self.state = EnvState(
            np.zeros((num_envs, 3)),
            np.zeros((num_envs, k, 2)),
            np.zeros(num_envs, np.int64),
            np.zeros((num_envs, n, k), np.float32),
            np.zeros((num_envs, 3)),
            np.zeros((num_envs, k), bool),
            np.zeros((num_envs, 2)),
            np.zeros((num_envs, 2), np.int8),
            np.zeros((num_envs, 2)),
        )
        self._r_both = np.empty((2, num_envs, k), np.float32)  # r of agent and heuristic links
        self._h_both = np.empty((2, num_envs, 1), np.float32)  # their heights
        # what is summed over the users, in one einsum: both rates, the uplink SNR in dB and linear
        self._per_user = np.empty((4, num_envs, k), np.float32)
        self._no_shaping = np.zeros(num_envs)
        self._no_shaping.flags.writeable = False  # shared by every step's info
        self.belief = BeliefFilter(cfg, num_envs) if cfg.observe_belief else None
        self._needs_reset = True

    # ------------------------------------------------------------------ reset

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all envs (or those in `options["reset_mask"]`).

        `seed`: an int seeds env i with `seed + i` (Gymnasium's convention), a list gives
        one seed per env. `options`: `uav_position` ([3] or [B, 3]), `user_positions`
        ([K, 2] or [B, K, 2]) and `cluster_center` ([2] or [B, 2]; this reset's episode only) place
        the UAV, the users and the cluster exactly; `elapsed_steps` ([B] ints in
        [0, T)) starts each episode that many slots into its time limit (a sampler staggers the
        envs' phases with it).
        """
        b = self.num_envs
        options = dict(options or {})
        valid = ("uav_position", "user_positions", "cluster_center", "reset_mask", "elapsed_steps")
        unknown = set(options) - set(valid)
        if unknown:
            raise ValueError(f"reset options: unknown {sorted(unknown)}; valid: {', '.join(valid)}")
        mask = (
            np.ones(b, bool)
            if options.get("reset_mask") is None
            else np.asarray(options["reset_mask"], bool)
        )
        if mask.shape != (b,):
            raise ValueError(f"reset options: reset_mask must have shape ({b},), got {mask.shape}")
        ids = np.flatnonzero(mask)
        if seed is not None:
            seeds = [seed + i for i in range(b)] if isinstance(seed, int) else list(seed)
            if len(seeds) != b:
                raise ValueError(f"seed: expected an int or {b} seeds, got {len(seeds)}")
            self.streams.seed(ids.tolist(), [seeds[i] for i in ids])
        uav = self._option("uav_position", options.get("uav_position"), (3,))
        users = self._option(
            "user_positions", options.get("user_positions"), (self.cfg.num_users, 2)
        )
        center = self._option("cluster_center", options.get("cluster_center"), (2,))
        self._reset_envs(ids, uav, users, center)
        if options.get("elapsed_steps") is not None:
            elapsed = np.asarray(options["elapsed_steps"])
            if elapsed.shape != (b,) or elapsed.min() < 0 or elapsed.max() >= self.cfg.max_steps:
                raise ValueError(
                    f"reset options: elapsed_steps must be {b} integers in [0, max_steps)"
                )
            self.state.t[ids] = elapsed[ids]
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

    def _reset_envs(
        self,
        ids: np.ndarray,
        uav: np.ndarray | None,
        users: np.ndarray | None,
        center: np.ndarray | None = None,
    ) -> None:
        """Draw new users, UAV start, cluster centre and the first RSS for envs `ids`: the
        per-env draws loop (each env has its own generator), the link arithmetic runs once."""
        cfg, s, k, n = self.cfg, self.state, self.cfg.num_users, len(ids)
        # one uniform fill per env (the per-env calls are the loop's cost), shaped for all at
        # once: user radius and angle, LoS, the two Box–Muller halves, the two fading draws
        # ([7, K] per env), the UAV start (3, used when `start` is random), then the cluster
        # centre's (2 when random, 1 for a list, none when fixed: fixed ones draw as before)
        extra = 2 if cfg.cluster_center == "random" else int(len(self._centers) > 1)
        draws = np.empty((n, 7 * k + 3 + extra))
        for j, i in enumerate(ids):
            self.streams.reset_rngs[i].random(out=draws[j])
        u = draws[:, : 7 * k].reshape(n, 7, k)
        if uav is not None:
            s.uav[ids] = uav[ids]
        elif cfg.start == "random":
            s.uav[ids] = self._lo + (self._hi - self._lo) * draws[:, 7 * k : 7 * k + 3]
        else:
            s.uav[ids] = cfg.start
        s.center[ids] = self._draw_centers(draws[:, 7 * k + 3 :]) if center is None else center[ids]
        mid = s.center[ids][:, None, :]
        drawn = users_in_disk(mid, cfg.cluster_radius, u[:, 0], u[:, 1])
        s.users[ids] = drawn if users is None else users[ids]
        rel = s.users[ids] - mid
        s.inside[ids] = np.einsum("ijk,ijk->ij", rel, rel) <= cfg.cluster_radius**2
        start = s.uav[ids]
        r = np.hypot(s.users[ids, :, 0] - start[:, 0:1], s.users[ids, :, 1] - start[:, 1:2])
        z = np.sqrt(-2.0 * np.log1p(-u[:, 3])) * np.cos(2 * math.pi * u[:, 4])  # Box–Muller
        tiny = np.finfo(np.float64).tiny  # an Exp(1) draw of exactly 0 would be a −inf dB fade
        up, down = (
            fading_db(np.maximum(-np.log1p(-x), tiny), cfg.nakagami_m) for x in (u[:, 5], u[:, 6])
        )
        channel = ChannelDraws(los_elevation_threshold(self.radio, u[:, 2]), z, *up, *down)
        links = evaluate_links(self.radio, start[:, 2:3], r, channel)
        s.t[ids] = 0
        s.wall[ids] = 0  # a start touches no wall, wherever it is
        s.origin[ids] = start[:, :2]
        s.rss_hist[ids] = ((links.snr_db - OBS_OFFSET_DB) / OBS_SCALE_DB)[:, None, :]
        s.last_action[ids] = 0.0
        if self.belief is not None:
            self.belief.reset(ids, start)
            self.belief.update(ids, start, s.rss_hist[ids, -1].mean(1), s.wall[ids])

    def _draw_centers(self, u: np.ndarray) -> np.ndarray:
        """[n, 2] centres from each env's `u` ([n, 2] random, [n, 1] a list, [n, 0] fixed)."""
        if self.cfg.cluster_center == "random":  # uniform over the square less the radius
            margin = self.cfg.area_half_width - self.cfg.cluster_radius
            return -margin + 2 * margin * u
        if u.shape[1]:  # one of the list, uniformly
            return self._centers[
                np.minimum((u[:, 0] * len(self._centers)).astype(int), len(self._centers) - 1)
            ]
        return np.broadcast_to(self._centers[0], (len(u), 2))

    # ------------------------------------------------------------------ step

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        # At B ~ 256 and K = 10 a numpy call costs more than its arithmetic, so each phase is
        # written for few calls: views, in-place updates, and float32 buffers filled via `out=`.
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        shaped = self.cfg.shaping_weight > 0
        center = self.state.center
        before = self.state.uav[:, :2] - center if shaped else None  # for the potential
        flight = self._fly(self._checked(actions))
        draws = self.streams.step_draws()
        users = move_users(
            self.state.users, self.state.inside, self.state.center, self.cfg.cluster_radius, draws
        )
        uav_offset = flight.uav[:2] - center.T  # the UAV relative to the cluster centre
        links = self._links(flight.uav[2], uav_offset, users, draws.channel)
        reward = slot_reward(self.cfg, flight, links)
        self._record(flight, links)
        if self.belief is not None:
            s = self.state
            self.belief.update(slice(None), s.uav, s.rss_hist[:, -1].mean(1), s.wall)
        info = self._telemetry(flight, uav_offset, links, reward)
        info["shaping"] = (
            distance_shaping(self.cfg, before, info["distance"]) if shaped else self._no_shaping
        )
        if shaped:
            reward = reward + info["shaping"]  # what the agent learns from; info["reward"] is r1/r2
        obs = self._observe()
        terminated = np.zeros(self.num_envs, bool)
        truncated = self.state.t >= self.cfg.max_steps
        if self._autoreset and truncated.any():
            info["final_obs"], info["_final_obs"] = obs, truncated.copy()
            # the reset writes into them; the info keeps the final state
            self.state.uav, self.state.center = self.state.uav.copy(), center.copy()
            self._reset_envs(np.flatnonzero(truncated), None, None)
            obs = self._observe()
        elif not self._autoreset and truncated.any():
            self._needs_reset = True
        return obs, reward, terminated, truncated, info

    def _checked(self, actions: np.ndarray) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 3)
        if not math.isfinite(a.sum()) and not np.isfinite(a).all():  # the sum is one cheap call
            raise ValueError("actions: must be finite")
        return a

    def _fly(self, action: np.ndarray) -> Flight:
        """Map the action to a velocity (`action_map`, after `squash`), move, clip into the area."""
        cfg = self.cfg
        # [3, B]: numpy broadcasts faster over rows than over the columns of [B, 3]
        commanded = np.ascontiguousarray(action.T)
        if cfg.squash == "tanh":
            commanded = np.tanh(commanded)
        elif cfg.squash == "radial":
            commanded = radial_squash(commanded, RADIAL_ROWS[cfg.action_map])
        elif cfg.squash == "clip":
            commanded = clip_squash(commanded, RADIAL_ROWS[cfg.action_map])
        if cfg.action_offset == "belief-mode":
            commanded = add_residual(self._filter_action(), commanded, RADIAL_ROWS[cfg.action_map])
        executed, speed, speed_violation, angle_violation, target = self._map_action(
            commanded, cfg, self.state.uav[:, 2]
        )
        target += self.state.uav.T  # the next position before the clip into the area
        uav = np.minimum(np.maximum(target, self._lo_col), self._hi_col)
        outside_m = np.abs(target - uav)
        boundary_violation = np.add(outside_m[0], outside_m[1])
        boundary_violation += outside_m[2]
        boundary_violation *= 1.0 / (cfg.v_max * cfg.dt)
        wall = np.sign(target[:2] - uav[:2]).astype(np.int8)  # geofence contact, as an event
        return Flight(
            uav, executed, speed, speed_violation, angle_violation, boundary_violation, wall
        )

    def _filter_action(self) -> np.ndarray:
        """[3, B]: the commanded action of the Bayes filter policy on this env's own belief
        (`uavbs.sim.policies.BeliefPolicy` when the profiles agree): to the most likely cell."""
        uav = self.state.uav
        velocity = toward(self.belief.mode_offset(uav), uav[:, 2], self.cfg)
        return np.ascontiguousarray(velocity_to_commanded(velocity, self.cfg, uav[:, 2]).T)

    def _links(
        self, uav_h: np.ndarray, uav_offset: np.ndarray, users: UserOffsets, channel: ChannelDraws
    ) -> Slot:
        """The agent's links (row 0) and the heuristic's (row 1) under the same draws, in float32."""
        cfg, radio = self.cfg, self.radio
        r_both, h_both = self._r_both, self._h_both
        dx = users.rel_x - uav_offset[0][:, None]
        dy = users.rel_y - uav_offset[1][:, None]
        np.sqrt(dx * dx + dy * dy, out=r_both[0])
        r_both[1] = users.r_center
        h_both[0, :, 0] = uav_h
        max_r = np.ascontiguousarray(users.r_center.T).max(
            0
        )  # down [K, B] columns, not along rows of K
        height_for_radius(max_r, cfg.beamwidth, cfg.h_min, cfg.h_max, out=h_both[1, :, 0])
        ls = large_scale(radio, h_both, r_both, channel.los_elevation, channel.z_shadow)
        per_user = self._per_user
        rates = downlink_rates(
            radio,
            ls,
            channel.fade_down_db,
            channel.fade_down_los_delta_db,
            cfg.num_users,
            out=per_user[:2],
        )
        agent = LargeScale(ls.los[0], ls.los_f[0], ls.db[0])  # the heuristic needs no uplink
        snr_db = uplink_snr_db(
            radio, agent, channel.fade_up_db, channel.fade_up_los_delta_db, out=per_user[2]
        )
        snr = np.multiply(snr_db, np.float32(math.log(10) / 10), out=per_user[3])
        np.exp(snr, out=snr)  # float32 holds ±380 dB
        # einsum sums each row the same way whatever B is (a matmul would not)
        sums = np.einsum("ijk->ij", per_user).astype(np.float64)  # [4, B]
        return Slot(rates[0].copy(), snr_db, agent.los, sums[0], sums[1], sums[2], sums[3])

    def _record(self, flight: Flight, links: Slot) -> None:
        """The state's clock, last action and RSS history."""
        s = self.state
        s.uav = flight.uav.T
        s.wall = flight.wall.T
        s.t += 1
        s.last_action = flight.executed.T
        if self.cfg.history > 1:
            s.rss_hist[:, :-1] = s.rss_hist[:, 1:].copy()
        np.multiply(
            links.snr_db - np.float32(OBS_OFFSET_DB),
            np.float32(1 / OBS_SCALE_DB),
            out=s.rss_hist[:, -1],
        )

    def _telemetry(
        self, flight: Flight, uav_offset: np.ndarray, links: Slot, reward: np.ndarray
    ) -> dict[str, Any]:
        """The spec §4 `info`; `flight.uav` is a fresh array every step, so its views stay valid."""
        uav = flight.uav
        return {
            "x": uav[0],
            "y": uav[1],
            "h": uav[2],
            "speed": flight.speed,
            "distance": np.hypot(uav_offset[0], uav_offset[1]),
            "rss_dbm": links.snr_db.astype(np.float64) + self.radio.noise_dbm,
            "rate": links.rate,
            "sum_rate": links.sum_rate,
            "heuristic_sum_rate": links.heuristic_sum_rate,
            "delta_r": links.sum_rate / links.heuristic_sum_rate,
            "log_sum_snr": np.log10(links.snr_sum),
            "speed_violation": flight.speed_violation,
            "angle_violation": flight.angle_violation,
            "boundary_violation": flight.boundary_violation,
            "reward": reward,
            "cluster_x": self.state.center[:, 0],
            "cluster_y": self.state.center[:, 1],
            "los": links.los,
        }

    def state_dict(self) -> dict[str, Any]:
        """The mutable state and the random streams, as tensors and plain values (for
        `torch.load(weights_only=True)`); the frozen config is not part of it."""
        import torch

        st = {k: torch.from_numpy(np.array(v)) for k, v in vars(self.state).items()}
        sd = {"state": st, "streams": self.streams.state_dict(), "needs_reset": self._needs_reset}
        if self.belief is not None:
            sd["belief"] = {
                k: torch.from_numpy(np.array(v)) for k, v in self.belief.state_dict().items()
            }
        return sd

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        for k, v in sd["state"].items():
            setattr(self.state, k, v.numpy().copy())
        self.streams.load_state_dict(sd["streams"])
        self._needs_reset = bool(sd["needs_reset"])
        if self.belief is not None:
            self.belief.load_state_dict({k: v.numpy() for k, v in sd["belief"].items()})

    def _observe(self) -> np.ndarray:
        cfg, s = self.cfg, self.state
        parts = [s.rss_hist.reshape(self.num_envs, -1)]
        if cfg.history > 1:
            parts.append(s.last_action)
        if self.belief is not None:
            parts.append(self.belief.summary(s.uav, cfg.belief_mode, cfg.belief_heading))
        if cfg.observe_odometry:
            parts.append(self._odometry())
        if cfg.observe_position or cfg.critic_position:
            parts.append(self._normalised_position())
        if cfg.critic_center:
            parts.append(s.center / cfg.area_half_width)
        if len(parts) == 1:
            return parts[0].copy()
        return np.concatenate(parts, axis=1).astype(np.float32)

    def _normalised_position(self) -> np.ndarray:
        """[B, 3]: 2(p − lo)/(hi − lo) − 1 of (x, y, h), each in [−1, 1]."""
        return 2.0 * (self.state.uav - self._lo) / (self._hi - self._lo) - 1.0

    def _odometry(self) -> np.ndarray:
        """[B, 5]: (x − x₀, y − y₀) / L, the normalised altitude and the wall event."""
        s = self.state
        moved = (s.uav[:, :2] - s.origin) / self.cfg.area_half_width
        return np.concatenate([moved, self._normalised_position()[:, 2:], s.wall], axis=1)


class UAVBSEnv(gym.Env):
    """One UAV-BS env: the vector env's code path with `num_envs = 1`, no autoreset."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, **kwargs: Any):
        self._vec = UAVBSVectorEnv(1, _autoreset=False, **kwargs)
        self.cfg = self._vec.cfg
        self.observation_space = self._vec.single_observation_space
        self.policy_observation_size = self._vec.policy_observation_size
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
