"""Action parameterisations (spec §3): each map from the policy's action to the UAV's move, and
`velocity_to_action`, their inverse (what the reference policies fly with).

A map takes the commanded actions [3, B] (after `squash`), the env config and the UAV's
altitudes h [B], and returns `Move`: (executed action, speed, speed violation, angle violation,
displacement), [3, B] or [B]; numpy broadcasts faster over rows than over the columns of [B, 3].
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from uavbs.config import EnvConfig

Move = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
ANGLE_SCALE = np.array([[math.pi], [math.pi / 2]])  # action → (azimuth, polar) − offset


def affine(commanded: np.ndarray, cfg: EnvConfig, h: np.ndarray) -> Move:
    """spec §3: clip into [-1, 1], penalise the overshoot, speed and angles by affine maps.
    Returns (executed action, speed, speed and angle violations, displacement), [3, B] or [B]."""
    executed = np.minimum(np.maximum(commanded, -1.0), 1.0)
    overshoot = np.abs(commanded - executed)
    speed = executed[0] * (0.5 * (cfg.v_max - cfg.v_min)) + (
        cfg.v_min + 0.5 * (cfg.v_max - cfg.v_min)
    )
    angles = executed[1:] * ANGLE_SCALE + ANGLE_SCALE  # azimuth [0, 2π], polar [0, π]
    sin, cos = np.sin(angles), np.cos(angles)
    displacement = np.empty((3, commanded.shape[1]))
    np.multiply(sin[1], cos[0], out=displacement[0])
    np.multiply(sin[1], sin[0], out=displacement[1])
    displacement[2] = cos[1]
    displacement *= speed * cfg.dt
    return executed, speed, overshoot[0], overshoot[1] + overshoot[2], displacement


def cartesian(commanded: np.ndarray, cfg: EnvConfig, h: np.ndarray) -> Move:
    """Velocity v_max·a in the unit ball (0 hovers); |a| > 1 flies at v_max along a and is
    penalised by |a| − 1 (the speed violation; there are no angles to violate)."""
    norm = np.sqrt(np.einsum("ij,ij->j", commanded, commanded))
    executed = commanded / np.maximum(norm, 1.0)
    speed = np.minimum(norm, 1.0) * cfg.v_max
    displacement = executed * (cfg.v_max * cfg.dt)
    return executed, speed, np.maximum(norm - 1.0, 0.0), np.zeros_like(norm), displacement


def altitude(commanded: np.ndarray, cfg: EnvConfig, h: np.ndarray) -> Move:
    """Horizontal velocity v_max·(a_x, a_y) in the unit disk (outside: v_max along it, penalised
    by |a_xy| − 1); a_z, clipped into [-1, 1] (overshoot penalised as the angles' would be),
    is the target altitude in [h_min, h_max], approached as far as the speed v_max allows."""
    norm = np.hypot(commanded[0], commanded[1])
    z = np.minimum(np.maximum(commanded[2], -1.0), 1.0)
    executed = np.vstack([commanded[:2] / np.maximum(norm, 1.0), z[None]])
    step = cfg.v_max * cfg.dt
    displacement = executed * step
    room = np.sqrt(np.maximum(step * step - displacement[0] ** 2 - displacement[1] ** 2, 0.0))
    target = cfg.h_min + (z + 1.0) * (0.5 * (cfg.h_max - cfg.h_min))
    displacement[2] = np.clip(target - h, -room, room)
    speed = np.sqrt(np.einsum("ij,ij->j", displacement, displacement)) / cfg.dt
    overshoot = np.abs(commanded[2] - z)
    return executed, speed, np.maximum(norm - 1.0, 0.0), overshoot, displacement


# Rows of the [3, B] action that `squash: radial` or `clip` treats as one vector: the map's disk
# or ball
RADIAL_ROWS = {"altitude": 2, "cartesian": 3}
# |v| of `radial_squash` and `clip_squash` at most: the maps' penalty |v| − 1 never rounds above 0
INSIDE = 1 - 1e-9


def radial_squash(u: np.ndarray, k: int) -> np.ndarray:
    """`squash: radial` of raw actions u [3, B]: its first k rows as one vector v,
        v ↦ min(tanh(|v|), 1 − 10⁻⁹)·v/|v|   (the identity to first order at 0),
    and tanh of each other row. So the velocity of the altitude (k = 2) or cartesian (k = 3)
    map never leaves its unit disk or ball, whatever u: tanh rounds to 1 in float64 from
    |v| ≈ 19, and the cap keeps the map's |v| − 1 (its penalty) from rounding above 0."""
    out = np.tanh(u)
    norm = np.sqrt(np.einsum("ij,ij->j", u[:k], u[:k]))
    scale = np.minimum(np.tanh(norm), INSIDE) / np.where(norm > 1e-12, norm, 1.0)
    out[:k] = u[:k] * np.where(norm > 1e-12, scale, 1.0)
    return out


def clip_squash(u: np.ndarray, k: int) -> np.ndarray:
    """`squash: clip` of raw actions u [3, B]: its first k rows as one vector v projected into the
    unit disk or ball,
        v ↦ v·min(1, (1 − 10⁻⁹)/|v|)   (the identity inside it),
    and each other row clipped into [−1, 1]. So speed is linear in |v| up to v_max, reached at
    |v| = 1 and kept beyond, unpenalised: noise about a mean outside the disk changes only the
    heading."""
    out = np.clip(u, -1.0, 1.0)
    norm = np.sqrt(np.einsum("ij,ij->j", u[:k], u[:k]))
    out[:k] = u[:k] * np.minimum(1.0, INSIDE / np.maximum(norm, 1e-300))
    return out


def radial_unsquash(a: np.ndarray, k: int) -> np.ndarray:
    """The raw action whose `radial_squash` is a [B, 3] (rows as envs, as `velocity_to_action`
    returns them): v ↦ atanh(|v|)·v/|v| on the first k columns, atanh on the others; |v| and the
    others are clipped just inside 1 (the squash never reaches it)."""
    out = np.arctanh(np.clip(a, -1 + 1e-7, 1 - 1e-7))
    norm = np.linalg.norm(a[:, :k], axis=1, keepdims=True)
    inside = np.minimum(norm, 1 - 1e-7)
    scale = np.arctanh(inside) / np.where(norm > 1e-12, norm, 1.0)
    out[:, :k] = a[:, :k] * np.where(norm > 1e-12, scale, 1.0)
    return out


# |raw heading| ≤ 3: tanh(3) = 0.995 of v_max, inputs of order 1 for the policy net
RAW_HEADING_LIMIT = 3.0


def unsquash_heading(u: np.ndarray, squash: str, limit: float = RAW_HEADING_LIMIT) -> np.ndarray:
    """[B, 2]: the raw horizontal action whose `squash` commands the heading u [B, 2] (|u| ≤ 1),
        radial: atanh(min(|u|, tanh L))·u/|u|,   tanh: atanh(clip(u, ±tanh L)),   none, clip: u,
    with L = `limit`; so a policy that copies it flies v_max·u (to tanh L of v_max), stopping on
    the mode included, where the heading itself needs the gain atanh(|u|)/|u| of a net."""
    if squash in ("none", "clip"):
        return u
    cap = math.tanh(limit)
    if squash == "tanh":
        return np.arctanh(np.clip(u, -cap, cap))
    norm = np.hypot(u[:, 0], u[:, 1])[:, None]
    return radial_unsquash(u * np.minimum(1.0, cap / np.maximum(norm, 1e-12)), 2)


MAPS: dict[str, Callable[[np.ndarray, EnvConfig, np.ndarray], Move]] = {
    "affine": affine,
    "cartesian": cartesian,
    "altitude": altitude,
}


def velocity_to_action(
    velocity: np.ndarray, cfg: EnvConfig, h: np.ndarray | None = None
) -> np.ndarray:
    """The action that executes `velocity` [B, 3] (m/s): `velocity_to_commanded`, then atanh of
    it under `squash: tanh` (`radial_unsquash` under `radial`; `clip` leaves it, being the
    identity inside the disk or ball)."""
    action = velocity_to_commanded(velocity, cfg, h)
    if cfg.squash == "tanh":
        action = np.arctanh(np.clip(action, -1 + 1e-7, 1 - 1e-7))
    elif cfg.squash == "radial":
        action = radial_unsquash(action, RADIAL_ROWS[cfg.action_map])
    return action


def velocity_to_commanded(
    velocity: np.ndarray, cfg: EnvConfig, h: np.ndarray | None = None
) -> np.ndarray:
    """The commanded action (what the map takes, after any squash) [B, 3] that executes
    `velocity` [B, 3] (m/s), its speed clipped into [v_min, v_max]: `action_map` affine (spec §3:
    speed, azimuth φ = atan2(v_y, v_x), polar θ = acos(v_z / |v|)), cartesian (v / v_max) or
    altitude (v_xy / v_max and the altitude h + v_z·Δt in the band, which needs the UAV's
    altitudes `h` [B])."""
    if cfg.action_map == "affine":
        action = _affine_action(velocity, cfg)
    else:
        speed = np.linalg.norm(velocity, axis=1, keepdims=True)
        action = velocity * (np.minimum(speed, cfg.v_max) / np.maximum(speed, 1e-12) / cfg.v_max)
    if cfg.action_map == "altitude":
        if h is None:
            raise ValueError("velocity_to_commanded: action_map 'altitude' needs the altitudes h")
        step = action[:, 2] * cfg.v_max * cfg.dt  # the vertical move within the speed limit
        target = np.clip(h + step, cfg.h_min, cfg.h_max)
        action[:, 2] = 2 * (target - cfg.h_min) / (cfg.h_max - cfg.h_min) - 1
    return action


def toward(offset: np.ndarray, h: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    """The Bayes filter policy's velocity [B, 3] (m/s): towards the horizontal `offset` [B, 2] (m)
    at min(v_max, |offset|/Δt), so that it stops on the point, and climbing to h_max from the
    altitudes `h` [B]."""
    dist = np.hypot(offset[:, 0], offset[:, 1])
    scale = np.minimum(cfg.v_max, dist / cfg.dt) / np.maximum(dist, 1e-9)
    climb = (cfg.h_max - h[:, None]) / cfg.dt
    return np.concatenate([offset * scale[:, None], climb], 1)


def add_residual(offset: np.ndarray, residual: np.ndarray, k: int) -> np.ndarray:
    """`action_offset`: the commanded action [3, B] of a base action `offset` [3, B] plus the
    policy's squashed `residual` [3, B]: with c = offset + residual, its first k rows (the disk
    or ball of the altitude (k = 2) or cartesian (k = 3) map) as one vector projected into the
    unit ball, c_v ↦ c_v / max(|c_v|, 1), and the other rows clipped into [-1, 1]; so the map
    never penalises it, and a residual −offset commands 0 (no horizontal move)."""
    c = offset + residual
    norm = np.sqrt(np.einsum("ij,ij->j", c[:k], c[:k]))
    c[:k] /= np.maximum(norm, 1.0)
    np.clip(c[k:], -1.0, 1.0, out=c[k:])
    return c


def _affine_action(velocity: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    speed = np.linalg.norm(velocity, axis=1)
    clipped = np.clip(speed, cfg.v_min, cfg.v_max)
    azimuth = np.mod(np.arctan2(velocity[:, 1], velocity[:, 0]), 2 * math.pi)
    polar = np.arccos(np.clip(velocity[:, 2] / np.maximum(speed, 1e-12), -1.0, 1.0))
    return np.stack(
        [
            2 * (clipped - cfg.v_min) / (cfg.v_max - cfg.v_min) - 1,
            azimuth / math.pi - 1,
            2 * polar / math.pi - 1,
        ],
        axis=1,
    )
