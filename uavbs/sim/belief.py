"""Where is the cluster? A grid Bayes filter from the RSS and the UAV's own motion (beyond the paper).

The measurement is one slot's mean normalised RSS over the K users, y_t (the observation's
units). A UAV at horizontal distance r from the cluster centre and height h sees
y_t ~ N(μ(r, h), s(r, h)²), where μ and s follow from the radio model of spec §2
(`rss_profile`): users uniform in the cluster disk, LoS with p_L(θ), shadowing N(μ_ξ, σ_ξ(θ)),
Nakagami-m or exponential fading, all in dB. The filter knows that profile and its own
displacement since the episode began (odometry), never its position nor the users': its grid
holds the cluster centre's offset from the start, with a uniform prior over every offset two
points of the search square can have. Each slot adds log N(y_t; μ(r_c, h), s²) to every
cell c (r_c: the UAV's distance to the cell), the slots taken as independent.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.special import digamma, polygamma

from uavbs.config import EnvConfig, profile_world
from uavbs.sim.actions import unsquash_heading
from uavbs.sim.radio import (
    OBS_OFFSET_DB,
    OBS_SCALE_DB,
    RadioParams,
    antenna_gain,
    elevation_deg,
    free_space_loss,
    los_probability,
    shadowing_std,
)

PROFILE_STEP_M = 10.0  # the profile's radius grid
PROFILE_HEIGHTS = 8  # heights tabulated across [h_min, h_max]
DISK_POINTS = 256  # quadrature points for the users in the cluster disk
DB = 10.0 / math.log(10.0)
IMPOSSIBLE = np.float32(-1e30)  # the log-posterior of a cell the cluster cannot be in


class RssProfile(NamedTuple):
    """μ and s of the slot's mean normalised RSS, [heights, radii], on regular grids."""

    heights: np.ndarray  # [H] m
    mean: np.ndarray  # [H, R]
    std: np.ndarray  # [H, R]

    def digest(self) -> str:
        """A short hash of the tabulated numbers: which profile a policy was trained with."""
        h = hashlib.sha256()
        for a in self:
            h.update(np.ascontiguousarray(a, np.float32).tobytes())
        return h.hexdigest()[:16]

    def at_heights(self, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """μ and s rows [B, R] at heights h [B]: linear in h between the tabulated heights."""
        hs = self.heights
        fh = np.clip((h - hs[0]) / (hs[1] - hs[0]), 0, len(hs) - 1 - 1e-9)
        ih, wh = fh.astype(np.int64), (fh % 1.0)[:, None].astype(np.float32)
        mean = self.mean[ih] * (1 - wh) + self.mean[ih + 1] * wh
        std = self.std[ih] * (1 - wh) + self.std[ih + 1] * wh
        return mean, std

    def lookup(self, r: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """μ, 1/s and log s at radii r [B, C] for heights h [B]: linear in h, the nearest tabulated
        radius (clamped at the grid's ends)."""
        mean, std = self.at_heights(h)
        n = mean.shape[1]
        ir = np.minimum(r * np.float32(1 / PROFILE_STEP_M) + np.float32(0.5), n - 1).astype(
            np.int32
        )
        ir += (np.arange(len(h), dtype=np.int32) * n)[:, None]  # flat indices into [B, R]
        return mean.ravel().take(ir), (1 / std).ravel().take(ir), np.log(std).ravel().take(ir)

    def log_likelihood(self, y: np.ndarray, h: np.ndarray) -> np.ndarray:
        """[B, R]: log N(y_b; μ(r_k, h_b), s(r_k, h_b)²) + ½·log 2π at every tabulated radius r_k,
        for measurements y [B] at heights h [B] (linear in h, as `lookup`)."""
        mean, std = self.at_heights(h)
        z = (y.astype(np.float32)[:, None] - mean) * (1 / std)
        return -(0.5 * z * z + np.log(std))


def _fading_db_moments(m: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """(mean, variance) of 10·log10 of the LoS Gamma(m, 1/m) and the NLoS Exp(1) power gain."""
    los = (DB * (digamma(m) - math.log(m)), DB**2 * polygamma(1, m))
    nlos = (-DB * float(np.euler_gamma), DB**2 * math.pi**2 / 6)
    return (float(los[0]), float(los[1])), nlos


def user_rss_moments(
    p: RadioParams, h: np.ndarray, rho: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of one user's uplink SNR in dB at height h, horizontal distance rho."""
    theta = elevation_deg(h, rho)
    fixed = DB * np.log(
        p.user_power
        * antenna_gain(h, rho, p)
        / (free_space_loss(np.hypot(h, rho), p.carrier_frequency) * p.noise_w)
    )
    (fl_m, fl_v), (fn_m, fn_v) = _fading_db_moments(p.nakagami_m)
    p_los = los_probability(theta, p.phi, p.psi)
    m_los, m_nlos = fixed - p.mu_los + fl_m, fixed - p.mu_nlos + fn_m
    v_los = shadowing_std(theta, p.a_los, p.c_los) ** 2 + fl_v
    v_nlos = shadowing_std(theta, p.a_nlos, p.c_nlos) ** 2 + fn_v
    mean = p_los * m_los + (1 - p_los) * m_nlos
    var = p_los * (v_los + m_los**2) + (1 - p_los) * (v_nlos + m_nlos**2) - mean**2
    return mean, var


def rss_profile(cfg: EnvConfig, max_radius: float) -> RssProfile:
    """μ(r, h), s(r, h) of the slot's mean normalised RSS over K users uniform in the disk.

    Per user the dB SNR is a LoS/NLoS mixture (`user_rss_moments`); over the disk (a sunflower
    quadrature of `DISK_POINTS`) μ = E[m(ρ)] and s² = (E[v(ρ)] + Var[m(ρ)]) / K: the users'
    placement counts as noise of the slot mean, as an observer who does not know it sees it.
    """
    p = RadioParams.from_config(cfg)
    i = np.arange(DISK_POINTS) + 0.5
    rad = cfg.cluster_radius * np.sqrt(i / DISK_POINTS)
    ang = i * math.pi * (3 - math.sqrt(5))  # golden angle
    ux, uy = rad * np.cos(ang), rad * np.sin(ang)
    radii = np.arange(0.0, max_radius + 2 * PROFILE_STEP_M, PROFILE_STEP_M)
    heights = np.linspace(cfg.h_min, cfg.h_max, PROFILE_HEIGHTS)
    rho = np.hypot(radii[:, None] - ux, uy)  # [R, P]: the UAV on the x axis, by symmetry
    mean = np.empty((len(heights), len(radii)))
    std = np.empty_like(mean)
    for j, h in enumerate(heights):
        m, v = user_rss_moments(p, np.full_like(rho, h), rho)
        mean[j] = m.mean(1)
        std[j] = np.sqrt((v.mean(1) + m.var(1)) / cfg.num_users)
    return RssProfile(
        heights,
        ((mean - OBS_OFFSET_DB) / OBS_SCALE_DB).astype(np.float32),
        (std / OBS_SCALE_DB).astype(np.float32),
    )


# profiles of this process by world, newest last; a few worlds at a time (an evaluation of many)
_PROFILES: dict[tuple[str, str, int, float], RssProfile] = {}
PROFILES_KEPT = 8


def profile_for(cfg: EnvConfig, max_radius: float) -> RssProfile:
    """`cfg.belief_profile`'s profile: spec §2's (`rss_profile`) or a measurement campaign's
    (`uavbs.sim.calibration`); computed once per process and world."""
    world = profile_world(cfg).model_dump_json()
    key = (world, cfg.belief_profile, cfg.belief_calibration_steps, max_radius)
    if key not in _PROFILES:
        if cfg.belief_profile == "calibrated":
            # imported here: calibration imports the env, which imports this module
            from uavbs.sim.calibration import calibrated_profile

            profile = calibrated_profile(cfg, max_radius)
        else:
            profile = rss_profile(cfg, max_radius)
        for a in profile:
            a.flags.writeable = False  # shared by every filter of the process
        _PROFILES[key] = profile
        while len(_PROFILES) > PROFILES_KEPT:
            del _PROFILES[next(iter(_PROFILES))]  # the oldest
    return _PROFILES[key]


def mode_heading(offset: np.ndarray, reach: float) -> np.ndarray:
    """[B, 2]: the heading to the mode at offset d [B, 2] (m) from the UAV, with reach = v_max·Δt,
        d / max(|d|, reach),
    a unit vector beyond one slot's reach that shrinks linearly to 0 at the mode: v_max times it
    is the filter policy's horizontal velocity (`actions.toward`), a map a policy net learns
    without the gain 1/reach."""
    return offset / np.maximum(np.hypot(offset[:, 0], offset[:, 1]), reach)[:, None]


@dataclass
class BeliefFilter:
    """The grid posterior of `num_envs` episodes over the cluster centre's offset from the start."""

    cfg: EnvConfig
    num_envs: int

    def __post_init__(self) -> None:
        cell, span = self.cfg.belief_cell, 2 * self.cfg.area_half_width
        g = np.arange(-span + cell / 2, span, cell, dtype=np.float32)
        gx, gy = np.meshgrid(g, g)
        # [2, C] offsets from the start (m), y-major
        self.cells = np.stack([gx.ravel(), gy.ravel()])
        self._axis = g / np.float32(PROFILE_STEP_M)  # the cells' x (and y) values, in radius steps
        # per cell 1, x, y, x², y²: the posterior's mass and moments in one matmul
        self._moments = np.stack([np.ones_like(self.cells[0]), *self.cells, *self.cells**2], 1)
        self.profile = profile_for(self.cfg, math.hypot(2 * span, 2 * span))
        self.log_post = np.zeros((self.num_envs, self.cells.shape[1]), np.float32)
        self.start = np.zeros((self.num_envs, 2))
        radii = self.profile.mean.shape[1]
        self._rows = (np.arange(self.num_envs, dtype=np.int32) * radii)[:, None]  # flat offsets

    def reset(self, ids: np.ndarray, uav: np.ndarray) -> None:
        """A uniform prior for the envs `ids`, whose episodes start at uav [len(ids), 3]."""
        self.log_post[ids] = 0.0
        self.start[ids] = uav[:, :2]

    def update(
        self, ids: np.ndarray | slice, uav: np.ndarray, y: np.ndarray, wall: np.ndarray
    ) -> None:
        """Add one slot: UAV at uav [n, 3], mean normalised RSS y [n], and `wall` [n, 2]: +1 / −1
        where the geofence stopped the slot's move at the high / low side of x or y (an event the
        UAV feels, `EnvState.wall`). Of the position the filter uses the displacement since the
        start (odometry) and the altitude; a UAV stopped at a wall knows the cluster is not beyond
        it, nor farther than the square's width behind it."""
        own = (uav[:, :2] - self.start[ids]).astype(np.float32)  # odometry
        n, steps = len(own), own * np.float32(1 / PROFILE_STEP_M)
        dx, dy = self._axis - steps[:, :1], self._axis - steps[:, 1:2]  # [n, G] in radius steps
        r = np.add((dy * dy)[:, :, None], (dx * dx)[:, None, :]).reshape(n, -1)  # [n, C], r²
        np.sqrt(r, out=r)
        r += 0.5
        ir = r.astype(np.int32)  # the nearest tabulated radius of every cell
        table = self.profile.log_likelihood(y, uav[:, 2])  # [n, R]
        np.minimum(ir, table.shape[1] - 1, out=ir)
        ir += self._rows[:n]
        lp = self.log_post[ids] + table.ravel().take(ir)
        lp -= lp.max(1, keepdims=True)
        high, low = wall > 0, wall < 0
        if high.any() or low.any():
            span = 2 * self.cfg.area_half_width
            beyond = np.zeros(lp.shape, bool)
            for axis in (0, 1):
                c, o = self.cells[axis], own[:, axis : axis + 1]
                beyond |= high[:, axis : axis + 1] & ((c > o) | (c < o - span))
                beyond |= low[:, axis : axis + 1] & ((c < o) | (c > o + span))
            lp[beyond] = IMPOSSIBLE
        self.log_post[ids] = lp

    def summary(self, uav: np.ndarray, mode: bool = False, heading: bool = False) -> np.ndarray:
        """[B, 3]: the posterior mean of the centre relative to the UAV (x, y) and the posterior's
        spread √(var_x + var_y), divided by the area's half width; with `mode`, then the most
        likely cell relative to the UAV (x, y) on the same scale; with `heading`, then
        `mode_heading` (x, y), as the raw action that commands it under `belief_heading_scale:
        action` (`actions.unsquash_heading`)."""
        m = np.exp(self.log_post) @ self._moments  # [B, 5]: mass, first and second moments
        mean, second = m[:, 1:3] / m[:, :1], m[:, 3:5] / m[:, :1]  # offsets from the start
        spread = np.sqrt(np.maximum(second - mean**2, 0).sum(1, keepdims=True))
        here = uav[:, :2] - self.start
        parts = [mean - here, spread]
        offset = self.mode_offset(uav) if mode or heading else None  # one argmax for both
        if mode:
            parts.append(offset)
        out = np.concatenate(parts, 1) / self.cfg.area_half_width
        if heading:
            u = mode_heading(offset, self.cfg.v_max * self.cfg.dt)
            if self.cfg.belief_heading_scale == "action":
                u = unsquash_heading(u, self.cfg.squash)
            out = np.concatenate([out, u], 1)
        return out.astype(np.float32)

    def mode(self) -> np.ndarray:
        """[B, 2]: the most likely cell's offset from the start (the first of equals)."""
        return self.cells[:, self.log_post.argmax(1)].T

    def mode_offset(self, uav: np.ndarray) -> np.ndarray:
        """[B, 2] (m): the most likely cell relative to the UAV at uav [B, 3] (by its odometry)."""
        return self.mode() - (uav[:, :2] - self.start)

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"log_post": self.log_post, "start": self.start}

    def load_state_dict(self, sd: dict[str, np.ndarray]) -> None:
        self.log_post, self.start = np.array(sd["log_post"]), np.array(sd["start"])
