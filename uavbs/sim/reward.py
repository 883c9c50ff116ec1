"""The reward of spec §3 and the optional distance shaping, per slot for a batch of envs."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from uavbs.config import EnvConfig

if TYPE_CHECKING:
    from uavbs.sim.env import Flight, Slot


def slot_reward(cfg: EnvConfig, flight: Flight, links: Slot) -> np.ndarray:
    """r1 or r2 from S = Σ_k (R_k + w·snr_k) and Δ_a = speed + angle + boundary violations:
    r1 = r1_violation_scale·S − penalty_coef·Δ_a where Δ_a > 0, else S; r2 = S − penalty_coef·Δ_a.
    snr_k is in dB (`rss_term: db`) or linear."""
    total = cfg.snr_weight * (links.snr_db_sum if cfg.rss_term == "db" else links.snr_sum)
    total += links.sum_rate
    delta_a = flight.speed_violation + flight.angle_violation
    delta_a += flight.boundary_violation
    if cfg.reward == "r1":
        return np.where(
            delta_a > 0, cfg.r1_violation_scale * total - cfg.penalty_coef * delta_a, total
        )
    return total - cfg.penalty_coef * delta_a


def distance_shaping(cfg: EnvConfig, before: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Potential-based shaping γ·Φ(s′) − Φ(s), Φ = −w·distance / (v_max·Δt), from the UAV's
    offset to the centre before the move [B, 2] and its distance after (Ng et al. 1999: the
    optimal policy is kept when γ is the learner's)."""
    scale = cfg.shaping_weight / (cfg.v_max * cfg.dt)
    return scale * (np.hypot(before[:, 0], before[:, 1]) - cfg.shaping_gamma * distance)
