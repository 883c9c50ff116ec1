"""The air-to-ground radio model of SPEC §2, as small vectorised numpy functions.

Arrays carry any leading shape, typically `(num_envs, K)`: `h` is the UAV altitude
(broadcast against the users), `r` the horizontal UAV-user distance. Angles are in
degrees where the Al-Hourani formulas want degrees (`elevation_deg`); passing radians
there is a classic bug of public simulators, and the tests pin it down.

`RadioParams` is the frozen parameter object: the table row of the chosen radio
environment plus the antenna, frequency, power and fading constants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from uavbs.config import RADIO_NAMES, EnvConfig

SPEED_OF_LIGHT = 299_792_458.0

# The paper's Table I (from Al-Hourani et al.): phi, psi, mu_L, mu_N, a_L, a_N, c_L, c_N.
RADIO_TABLE: dict[str, tuple[float, float, float, float, float, float, float, float]] = {
    "high-rise": (27.23, 0.08, 1.5, 29.0, 7.37, 37.08, 0.03, 0.03),
    "dense-urban": (12.08, 0.11, 1.0, 20.0, 8.96, 35.97, 0.04, 0.04),
    "urban": (9.61, 0.16, 0.6, 17.0, 10.39, 29.6, 0.05, 0.03),
    "suburban": (4.88, 0.43, 0.0, 18.0, 11.25, 32.17, 0.06, 0.03),
}
assert tuple(RADIO_TABLE) == RADIO_NAMES


@dataclass(frozen=True)
class RadioParams:
    """Frozen radio constants of one environment (SPEC §2)."""

    name: str
    phi: float
    psi: float
    mu_los: float
    mu_nlos: float
    a_los: float
    a_nlos: float
    c_los: float
    c_nlos: float
    beamwidth: float = math.pi / 3
    main_lobe_const: float = 2.6
    side_lobe_ratio: float = 100.0
    carrier_frequency: float = 2e9
    noise_dbm: float = -170.0
    uav_power: float = 1.0
    user_power: float = 1.0
    nakagami_m: float = 10.0

    @property
    def main_gain(self) -> float:
        """G = 2.6 / w²."""
        return self.main_lobe_const / self.beamwidth**2

    @property
    def side_gain(self) -> float:
        """g = G / 100."""
        return self.main_gain / self.side_lobe_ratio

    @property
    def noise_w(self) -> float:
        return 10.0 ** ((self.noise_dbm - 30.0) / 10.0)

    @classmethod
    def from_name(cls, name: str, **overrides: float) -> RadioParams:
        if name not in RADIO_TABLE:
            raise ValueError(f"radio: unknown radio {name!r}; valid: {', '.join(RADIO_NAMES)}")
        return cls(name, *RADIO_TABLE[name], **overrides)

    @classmethod
    def from_config(cls, cfg: EnvConfig) -> RadioParams:
        return cls.from_name(
            cfg.radio,
            beamwidth=cfg.beamwidth,
            main_lobe_const=cfg.main_lobe_const,
            side_lobe_ratio=cfg.side_lobe_ratio,
            carrier_frequency=cfg.carrier_frequency,
            noise_dbm=cfg.noise_dbm,
            uav_power=cfg.uav_power,
            user_power=cfg.user_power,
            nakagami_m=cfg.nakagami_m,
        )


def elevation_deg(h: np.ndarray, r: np.ndarray) -> np.ndarray:
    """θ = (180/π)·atan(H / r) in degrees; 90° straight below the UAV (r = 0)."""
    return np.degrees(np.arctan2(h, r))


def in_main_lobe(h: np.ndarray, r: np.ndarray, beamwidth: float) -> np.ndarray:
    """True iff atan(H / r) > π/2 − w/2 (radians): the user sees the down-pointing main lobe."""
    return np.arctan2(h, r) > (math.pi / 2 - beamwidth / 2)


def antenna_gain(h: np.ndarray, r: np.ndarray, p: RadioParams) -> np.ndarray:
    """G in the main lobe, g = G/100 outside."""
    return np.where(in_main_lobe(h, r, p.beamwidth), p.main_gain, p.side_gain)


def los_probability(theta_deg: np.ndarray, phi: float, psi: float) -> np.ndarray:
    """p_L = 1 / (1 + φ·exp(−ψ·(θ − φ))), θ in degrees."""
    return 1.0 / (1.0 + phi * np.exp(-psi * (theta_deg - phi)))


def shadowing_std(theta_deg: np.ndarray, a: float | np.ndarray, c: float | np.ndarray) -> np.ndarray:
    """σ_ξ = a_ξ·exp(−c_ξ·θ) dB, θ in degrees."""
    return a * np.exp(-c * theta_deg)


def free_space_loss(d: np.ndarray, carrier_frequency: float) -> np.ndarray:
    """FSPL = (4π f_c d / c)², linear (≥ 1 for d beyond a wavelength)."""
    scale = 4.0 * math.pi * carrier_frequency / SPEED_OF_LIGHT
    return (d * scale) ** 2


def received_power(
    tx_power: float, gain: np.ndarray, fading: np.ndarray, fspl: np.ndarray, excess_db: np.ndarray
) -> np.ndarray:
    """rss = P·G·h / (FSPL·χ), χ = 10^(U/10) a loss (Al-Hourani)."""
    return tx_power * gain * fading / (fspl * 10.0 ** (excess_db / 10.0))


def downlink_rate(snr: np.ndarray, num_users: int) -> np.ndarray:
    """R_k = (1/K)·log2(1 + snr_k) bit/s/Hz; snr already includes the P/K power share."""
    return np.log2(1.0 + snr) / num_users


class ChannelDraws(NamedTuple):
    """The randomness of one slot, per user; leading shape `(..., K)`.

    Up- and downlink share the LoS draw and the shadowing (large scale) and have their
    own small-scale fading. Both LoS and NLoS fading are drawn so that two positions
    (agent and heuristic) can be served under the same numbers (common random numbers).
    """

    u_los: np.ndarray  # U[0,1): LoS iff u_los < p_L
    z_shadow: np.ndarray  # N(0,1): U = μ + σ·z
    gamma_up: np.ndarray  # Gamma(m, 1) (divide by m for unit mean)
    exp_up: np.ndarray  # Exp(1)
    gamma_down: np.ndarray
    exp_down: np.ndarray


class Links(NamedTuple):
    los: np.ndarray  # bool
    rss: np.ndarray  # W, uplink received power at the UAV
    snr_db: np.ndarray  # 10·log10(rss/σ²)
    rate: np.ndarray  # bit/s/Hz, downlink, with the 1/K time share


def evaluate_links(
    p: RadioParams, h: np.ndarray, r: np.ndarray, draws: ChannelDraws, num_users: int | None = None
) -> Links:
    """Uplink RSS and downlink rate of every link for one slot's draws (SPEC §2).

    `h` broadcasts against `r`; `draws` broadcasts against both (so one draw can serve
    the agent's and the heuristic's positions at once). `num_users` is the K of the 1/K
    time and power share (default: the last axis of `r`). The arithmetic follows the dtype
    of the inputs (the env passes float32, its hot path; tests pass float64). It runs in
    dB, so a deep NLoS fade cannot underflow float32:
    snr_db = 10·log10(P·G/σ²) − 10·log10(FSPL) − U + 10·log10(h_up).
    Selections by the LoS mask are written `b + (a − b)·mask`, which numpy runs several
    times faster than `np.where` with scalar branches.
    """
    f = np.result_type(h, r).type  # scalars in the inputs' dtype keep float32 from promoting
    elev = np.arctan2(h, r)  # radians; computed once for the lobe test and θ
    theta = elev * f(180.0 / math.pi)
    lobe = elev > f(math.pi / 2 - p.beamwidth / 2)
    los = draws.u_los < los_probability(theta, f(p.phi), f(p.psi))
    lf = los.astype(theta.dtype)
    mu = f(p.mu_nlos) + f(p.mu_los - p.mu_nlos) * lf
    sigma = shadowing_std(theta, f(p.a_nlos) + f(p.a_los - p.a_nlos) * lf, f(p.c_nlos) + f(p.c_los - p.c_nlos) * lf)
    gain_db = f(10 * math.log10(p.side_gain)) + f(10 * math.log10(p.main_gain / p.side_gain)) * lobe
    fspl_1m_db = 10 * math.log10(free_space_loss(np.float64(1.0), p.carrier_frequency))
    fspl_db = np.log10(h * h + r * r) * f(10.0) + f(fspl_1m_db)  # 10·log10(FSPL(d)), d² = h² + r²
    large_db = gain_db - fspl_db - (mu + sigma * draws.z_shadow)  # G / (FSPL·χ) in dB
    inv_m = f(1.0 / p.nakagami_m)
    fade_up = draws.exp_up + (draws.gamma_up * inv_m - draws.exp_up) * lf
    fade_down = draws.exp_down + (draws.gamma_down * inv_m - draws.exp_down) * lf
    k = num_users or r.shape[-1]
    snr_db = large_db + np.log10(fade_up) * f(10.0) + f(10 * math.log10(p.user_power / p.noise_w))
    rss = np.exp((snr_db + f(10 * math.log10(p.noise_w))) * f(math.log(10) / 10))
    down_db = large_db + f(10 * math.log10(p.uav_power / k / p.noise_w))
    snr_down = np.exp(down_db * f(math.log(10) / 10)) * fade_down
    return Links(los, rss, snr_db, downlink_rate(snr_down, k))


def draw_channel(rng: np.random.Generator, shape: tuple[int, ...], m: float) -> ChannelDraws:
    """Independent draws for `shape` links (used by the oracle and by resets)."""
    return ChannelDraws(
        rng.random(shape),
        rng.standard_normal(shape),
        rng.standard_gamma(m, shape),
        rng.standard_exponential(shape),
        rng.standard_gamma(m, shape),
        rng.standard_exponential(shape),
    )
