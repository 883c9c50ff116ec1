"""The air-to-ground radio model of spec §2, as small vectorised numpy functions.

Arrays carry any leading shape, typically `(num_envs, K)`: `h` is the UAV altitude
(broadcast against the users), `r` the horizontal UAV-user distance. Angles are in
degrees where the Al-Hourani formulas want degrees (`elevation_deg`); passing radians
there is a classic bug of public simulators, and the tests pin it down.

`RadioParams` is the frozen parameter object: the table row of the chosen radio
environment plus the antenna, frequency, power and fading constants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from uavbs.config import RADIO_NAMES, EnvConfig
from uavbs.sim.fading import fading_db

SPEED_OF_LIGHT = 299_792_458.0
OBS_OFFSET_DB, OBS_SCALE_DB = 100.0, 30.0  # the observation = (snr_db − 100) / 30, order one

# The paper's Table I (from Al-Hourani et al.): phi, psi, mu_L, mu_N, a_L, a_N, c_L, c_N.
RADIO_TABLE: dict[str, tuple[float, float, float, float, float, float, float, float]] = {
    "high-rise": (27.23, 0.08, 1.5, 29.0, 7.37, 37.08, 0.03, 0.03),
    "dense-urban": (12.08, 0.11, 1.0, 20.0, 8.96, 35.97, 0.04, 0.04),
    "urban": (9.61, 0.16, 0.6, 17.0, 10.39, 29.6, 0.05, 0.03),
    "suburban": (4.88, 0.43, 0.0, 18.0, 11.25, 32.17, 0.06, 0.03),
}
assert tuple(RADIO_TABLE) == RADIO_NAMES


# The `EnvConfig` fields that `RadioParams` carries beside the table row (their defaults live there).
CONFIG_FIELDS = (
    "beamwidth",
    "main_lobe_const",
    "side_lobe_ratio",
    "carrier_frequency",
    "noise_dbm",
    "uav_power",
    "user_power",
    "nakagami_m",
)


@dataclass(frozen=True)
class RadioParams:
    """Frozen radio constants of one environment (spec §2): a table row and the `CONFIG_FIELDS`."""

    name: str
    phi: float
    psi: float
    mu_los: float
    mu_nlos: float
    a_los: float
    a_nlos: float
    c_los: float
    c_nlos: float
    beamwidth: float
    main_lobe_const: float
    side_lobe_ratio: float
    carrier_frequency: float
    noise_dbm: float
    uav_power: float
    user_power: float
    nakagami_m: float
    # the link arithmetic's scalars in float32 and float64, made once with the object
    link_constants: dict[str, _LinkConstants] = field(
        init=False, repr=False, compare=False, default_factory=dict
    )

    def __post_init__(self) -> None:
        for dtype in (np.dtype(np.float32), np.dtype(np.float64)):
            self.link_constants[dtype.char] = _make_constants(self, dtype)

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
        """The row `name` with the `EnvConfig` defaults, or `overrides` of its radio fields."""
        if name not in RADIO_TABLE:
            raise ValueError(f"radio: unknown radio {name!r}; valid: {', '.join(RADIO_NAMES)}")
        return cls.from_config(EnvConfig(radio=name, **overrides))

    @classmethod
    def from_config(cls, cfg: EnvConfig) -> RadioParams:
        return cls(
            cfg.radio,
            *RADIO_TABLE[cfg.radio],
            **{name: getattr(cfg, name) for name in CONFIG_FIELDS},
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


def shadowing_std(
    theta_deg: np.ndarray, a: float | np.ndarray, c: float | np.ndarray
) -> np.ndarray:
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


class ChannelDraws(NamedTuple):
    """The randomness of one slot, per user; leading shape `(..., K)`.

    Up- and downlink share the LoS draw and the shadowing (large scale) and have their
    own small-scale fading. Each fading comes from one Exp(1) draw e (`uavbs.sim.fading`):
    the NLoS (Rayleigh) gain is e, the LoS (Nakagami-m) gain its Gamma quantile, so two
    positions in different LoS states still share the draw (common random numbers).
    They are carried in dB, as the link arithmetic wants them.
    """

    los_elevation: np.ndarray  # rad: LoS iff the elevation exceeds it, p_L⁻¹(u) of a U[0,1) draw u
    z_shadow: np.ndarray  # N(0,1): U = μ + σ·z
    fade_up_db: np.ndarray  # 10·log10(e_up), the NLoS gain
    fade_up_los_delta_db: np.ndarray  # LoS gain − NLoS gain, dB
    fade_down_db: np.ndarray
    fade_down_los_delta_db: np.ndarray


class Links(NamedTuple):
    los: np.ndarray  # bool
    rss: np.ndarray  # W, uplink received power at the UAV
    snr_db: np.ndarray  # 10·log10(rss/σ²)
    rate: np.ndarray  # bit/s/Hz, downlink, with the 1/K time share


def los_elevation_threshold(p: RadioParams, u: np.ndarray) -> np.ndarray:
    """p_L⁻¹(u) in radians: the link is LoS iff u < p_L(θ) iff θ > p_L⁻¹(u), as p_L increases.

    From u = 1/(1 + φ·exp(−ψ(θ − φ))): θ = φ + (ln φ + ln(u / (1 − u))) / ψ degrees
    (−∞ at u = 0: always LoS, as p_L > 0).
    """
    with np.errstate(divide="ignore"):
        logit = np.log(u / (1 - u))
    logit *= math.pi / 180 / p.psi
    logit += (p.phi + math.log(p.phi) / p.psi) * math.pi / 180
    return logit


class _LinkConstants(NamedTuple):
    """The scalars of the dB link arithmetic, in one dtype (so float32 arrays stay float32)."""

    neg_c_nlos_deg: np.generic  # −c_N·180/π: ln σ_N = ln a_N − c_N·θ with θ in radians
    log_a_nlos: np.generic
    los_log_sigma: np.generic  # ln(a_L/a_N), the LoS change of ln σ when c_L = c_N
    los_c_deg: np.generic  # (c_N − c_L)·180/π, the LoS change of the θ slope
    los_mu: np.generic  # μ_L − μ_N
    main_lobe_elevation: np.generic  # π/2 − w/2
    main_lobe_db: np.generic  # 10·log10(G/g)
    base_db: np.generic  # 10·log10(g) − 10·log10(FSPL at 1 m) − μ_N
    uplink_db: np.generic  # 10·log10(P_user/σ²)
    downlink_db: np.generic  # 10·log10(P_uav/σ²), before the 1/K power share
    db_to_neper: np.generic  # ln 10 / 10
    minus_ten: np.generic


def _constants(p: RadioParams, dtype: np.dtype) -> _LinkConstants:
    """The constants of `p` in `dtype`: those `p` made (float32, float64), else made now."""
    made = p.link_constants.get(dtype.char)
    return made if made is not None else _make_constants(p, dtype)


def _make_constants(p: RadioParams, dtype: np.dtype) -> _LinkConstants:
    f, deg = dtype.type, 180.0 / math.pi
    fspl_1m_db = 20 * math.log10(4.0 * math.pi * p.carrier_frequency / SPEED_OF_LIGHT)
    return _LinkConstants(
        *map(
            f,
            (
                -p.c_nlos * deg,
                math.log(p.a_nlos),
                math.log(p.a_los / p.a_nlos),
                (p.c_nlos - p.c_los) * deg,
                p.mu_los - p.mu_nlos,
                math.pi / 2 - p.beamwidth / 2,
                10 * math.log10(p.side_lobe_ratio),
                10 * math.log10(p.side_gain) - fspl_1m_db - p.mu_nlos,
                10 * math.log10(p.user_power / p.noise_w),
                10 * math.log10(p.uav_power / p.noise_w),
                math.log(10) / 10,
                -10.0,
            ),
        )
    )


class LargeScale(NamedTuple):
    """What up- and downlink share: the LoS state and G / (FSPL·χ) in dB."""

    los: np.ndarray  # bool
    los_f: np.ndarray  # the same as 0/1 in the arithmetic's dtype
    db: np.ndarray  # 10·log10(G) − 10·log10(FSPL) − U


def large_scale(
    p: RadioParams, h: np.ndarray, r: np.ndarray, los_elevation: np.ndarray, z_shadow: np.ndarray
) -> LargeScale:
    """LoS draw, antenna gain, free-space loss and excess loss of every link, in dB.

    `h` broadcasts against `r`, the draws against both. The arithmetic follows the dtype of
    `h` and `r` (the env passes float32). Written for few numpy calls, since at the env's
    batch sizes each call costs more than its arithmetic: LoS is one comparison against the
    draw's elevation threshold, σ = exp(ln a − c θ) with (ln a, c) of the drawn state, and
    selections by the LoS mask are `b + (a − b)·mask`, several times faster in numpy than
    `np.where` with scalar branches.
    """
    elev = np.arctan2(h, r)  # radians; θ = deg·elev
    k = _constants(p, elev.dtype)  # scalars in the inputs' dtype keep float32 from promoting
    full = elev.shape
    n = len(full)  # draws that fit the trailing axes of elev broadcast into it (the env's case)
    if (
        full[n - los_elevation.ndim :] != los_elevation.shape
        or full[n - z_shadow.ndim :] != z_shadow.shape
    ):
        full = np.broadcast_shapes(full, los_elevation.shape, z_shadow.shape)  # e.g. the oracle
        elev = np.broadcast_to(elev, full)  # in-place updates need the full shape
    los = elev > los_elevation
    lf = los.astype(elev.dtype)
    log_sigma = elev * k.neg_c_nlos_deg
    log_sigma += k.log_a_nlos
    if p.c_los == p.c_nlos:  # high-rise and dense-urban: the LoS change of ln σ is a constant
        log_sigma += lf * k.los_log_sigma
    else:
        log_sigma += lf * (elev * k.los_c_deg + k.los_log_sigma)
    excess = np.exp(log_sigma, out=log_sigma)
    excess *= z_shadow
    excess += lf * k.los_mu
    db = np.log10(np.add(r * r, h * h))
    db *= k.minus_ten  # −10·log10(FSPL(d)) up to a constant, d² = h² + r²
    db = db - excess if db.shape != full else np.subtract(db, excess, out=db)
    db += (elev > k.main_lobe_elevation) * k.main_lobe_db
    db += k.base_db
    return LargeScale(los, lf, db)


def uplink_snr_db(
    p: RadioParams,
    ls: LargeScale,
    fade_db: np.ndarray,
    los_delta_db: np.ndarray,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """10·log10(rss/σ²) = 10·log10(P·G·h_up / (FSPL·χ·σ²)), h_up Nakagami (LoS) or Exp (NLoS)."""
    out = np.add(ls.db, fade_db, out=out)
    out += ls.los_f * los_delta_db
    out += _constants(p, ls.db.dtype).uplink_db
    return out


def downlink_rates(
    p: RadioParams,
    ls: LargeScale,
    fade_db: np.ndarray,
    los_delta_db: np.ndarray,
    num_users: int,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """R_k = (1/K)·log2(1 + (P/K)·G·h_down / (FSPL·χ·σ²)) bit/s/Hz."""
    k = _constants(p, ls.db.dtype)
    snr_db = np.add(ls.db, fade_db, out=out)
    snr_db += ls.los_f * los_delta_db
    snr_db += k.downlink_db - 10 * math.log10(num_users)  # a Python float keeps the dtype (NEP 50)
    snr_db *= k.db_to_neper
    snr = np.exp(snr_db, out=snr_db)
    snr += 1.0
    rate = np.log2(snr, out=snr)
    rate /= num_users
    return rate


def evaluate_links(
    p: RadioParams, h: np.ndarray, r: np.ndarray, draws: ChannelDraws, num_users: int | None = None
) -> Links:
    """Uplink RSS and downlink rate of every link for one slot's draws (spec §2).

    `h` broadcasts against `r`; `draws` broadcasts against both (so one draw can serve
    the agent's and the heuristic's positions at once). `num_users` is the K of the 1/K
    time and power share (default: the last axis of `r`). It runs in dB, so a deep NLoS
    fade cannot underflow float32: snr_db = 10·log10(P·G/σ²) − 10·log10(FSPL) − U + 10·log10(h_up).
    """
    k = num_users or r.shape[-1]
    ls = large_scale(p, h, r, draws.los_elevation, draws.z_shadow)
    snr_db = uplink_snr_db(p, ls, draws.fade_up_db, draws.fade_up_los_delta_db)
    f = ls.db.dtype.type
    rss = np.exp((snr_db + f(10 * math.log10(p.noise_w))) * f(math.log(10) / 10))
    return Links(
        ls.los,
        rss,
        snr_db,
        downlink_rates(p, ls, draws.fade_down_db, draws.fade_down_los_delta_db, k),
    )


def draw_channel(rng: np.random.Generator, shape: tuple[int, ...], p: RadioParams) -> ChannelDraws:
    """Independent float64 draws for `shape` links from one generator (the oracle's Monte Carlo of
    the expected sum-rate). The env shapes its own per-env uniforms instead, so that a vector
    env equals single envs bit for bit: `_reset_envs` in float64 (one Box–Muller half), and
    `EnvStreams._derive` in float32 blocks (both halves): three samplers of one distribution."""
    tiny = np.finfo(np.float64).tiny  # an Exp(1) draw of exactly 0 would be a −inf dB fade
    u, z = rng.random(shape), rng.standard_normal(shape)
    up = fading_db(np.maximum(rng.standard_exponential(shape), tiny), p.nakagami_m)
    down = fading_db(np.maximum(rng.standard_exponential(shape), tiny), p.nakagami_m)
    return ChannelDraws(los_elevation_threshold(p, u), z, *up, *down)
