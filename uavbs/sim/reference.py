"""Reference placements that know everything the agent does not (spec §3).

* heuristic: hover over the cluster centre at the lowest height that puts every user in
  the main lobe, `clip(max_k r_k·tan(π/2 − w/2), H_min, H_max)` — the paper's baseline.
* oracle: the best *fixed* hover point for given users, by search over (x, y, h) on the
  Monte-Carlo expected sum-rate with common random numbers across candidates. It bounds
  any hovering policy and shows how far the heuristic is from optimal.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from uavbs.config import EnvConfig
from uavbs.sim.radio import RadioParams, draw_channel, evaluate_links
from uavbs.sim.users import users_in_disk


def heuristic_height(
    user_r: np.ndarray, beamwidth: float, h_min: float, h_max: float, out: np.ndarray | None = None
) -> np.ndarray:
    """clip(max_k r_k · tan(π/2 − w/2), H_min, H_max); `user_r` is [..., K] distances to the centre."""
    return height_for_radius(user_r.max(axis=-1), beamwidth, h_min, h_max, out)


def height_for_radius(
    max_r: np.ndarray, beamwidth: float, h_min: float, h_max: float, out: np.ndarray | None = None
) -> np.ndarray:
    """clip(R · tan(π/2 − w/2), H_min, H_max) for the farthest user's distance R (overwrites `max_r`)."""
    max_r *= max_r.dtype.type(math.tan(math.pi / 2 - beamwidth / 2))
    return np.minimum(np.maximum(max_r, h_min, out=out), h_max, out=out)


def expected_sum_rate(
    radio: RadioParams,
    points: np.ndarray,
    users: np.ndarray,
    draws_seed: int = 0,
    samples: int = 512,
) -> np.ndarray:
    """E[Σ_k R_k] at each hover point `points` [P, 3] for users [K, 2], by Monte Carlo.

    The same `samples` draws serve every point (common random numbers), so differences
    between points are not blurred by sampling noise.
    """
    k = users.shape[0]
    draws = draw_channel(np.random.default_rng(draws_seed), (samples, 1, k), radio)
    out = np.empty(points.shape[0])
    for start in range(0, points.shape[0], 256):  # bound memory: 256 × samples × K
        p = points[start : start + 256]
        r = np.hypot(users[None, :, 0] - p[:, None, 0], users[None, :, 1] - p[:, None, 1])
        links = evaluate_links(radio, p[None, :, 2:3], r[None], draws)
        out[start : start + 256] = links.rate.sum(-1).mean(0)
    return out


class OracleResult(NamedTuple):
    position: np.ndarray  # best (x, y, h)
    sum_rate: float  # its expected sum-rate (bit/s/Hz)
    heuristic_position: np.ndarray
    heuristic_sum_rate: float
    ratio: float  # oracle / heuristic


def oracle_hover(
    cfg: EnvConfig,
    users: np.ndarray,
    samples: int = 512,
    seed: int = 0,
    refinements: int = 3,
    center: tuple[float, float] | None = None,
) -> OracleResult:
    """Best fixed hover point for users [K, 2] around the cluster `center` (default: the config's
    fixed one) on the expected sum-rate.

    A coarse grid over the cluster's neighbourhood (the cluster box widened by its
    radius on each side) and the whole altitude band, then `refinements` rounds of a
    finer grid around the best point, each a third of the previous span.
    """
    radio = RadioParams.from_config(cfg)
    users = np.asarray(users, dtype=float)
    if center is None and cfg.fixed_center is None:
        raise ValueError("oracle_hover: the cluster centre changes per episode; pass the episode's")
    cx, cy = center or cfg.fixed_center
    L = cfg.area_half_width
    user_r = np.hypot(users[:, 0] - cx, users[:, 1] - cy)
    h_heur = float(heuristic_height(user_r, cfg.beamwidth, cfg.h_min, cfg.h_max))
    heur = np.array([cx, cy, h_heur])
    half = np.array([2 * cfg.cluster_radius, 2 * cfg.cluster_radius, (cfg.h_max - cfg.h_min) / 2])
    center = np.array([cx, cy, (cfg.h_min + cfg.h_max) / 2])
    best, best_rate = heur, -np.inf
    for _ in range(refinements + 1):
        axes = [np.linspace(c - s, c + s, 13) for c, s in zip(center, half, strict=True)]
        axes[0], axes[1] = np.clip(axes[0], -L, L), np.clip(axes[1], -L, L)
        axes[2] = np.clip(axes[2], cfg.h_min, cfg.h_max)
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        rates = expected_sum_rate(radio, grid, users, seed, samples)
        i = int(np.argmax(rates))
        if rates[i] > best_rate:
            best, best_rate = grid[i], float(rates[i])
        center, half = best, half / 3
    heur_rate = float(expected_sum_rate(radio, heur[None], users, seed, samples)[0])
    return OracleResult(best, best_rate, heur, heur_rate, best_rate / heur_rate)


def oracle_draws(cfg: EnvConfig, draws: int, samples: int = 256) -> list[OracleResult]:
    """`oracle_hover` for `draws` placements of the users in `cfg`'s fixed cluster, placement d
    drawn from a generator seeded d (the same placements for every radio)."""

    if cfg.fixed_center is None:
        raise ValueError("oracle_draws: needs a fixed cluster_center")
    out = []
    for d in range(draws):
        rng = np.random.default_rng(d)
        u = rng.random(cfg.num_users), rng.random(cfg.num_users)
        users = users_in_disk(cfg.fixed_center, cfg.cluster_radius, *u)
        out.append(oracle_hover(cfg, users, samples=samples))
    return out
