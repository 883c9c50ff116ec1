"""Nakagami-m fading by inversion, coupled to the Rayleigh (exponential) draw (spec §2).

The small-scale power gain is Gamma(m, 1/m) under LoS and Exp(1) under NLoS. Each link draws
one Exp(1) variate e; the NLoS gain is e and the LoS gain is the Gamma variate with the same CDF
value, X = F_Γ⁻¹(1 − exp(−e)) / m, exactly Gamma distributed since 1 − exp(−e) is uniform. One
draw keeps the agent and the heuristic on common random numbers when their LoS states differ.
The quantile is tabulated once per m in dB against ln e and looked up at the nearest grid point.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import special

# Grid in y = ln e: float32 Exp(1) draws are ≥ 1.2e-38 (clamped) and essentially < 50.
_Y0, _Y1, _N = -88.0, 4.0, 8192
DB_PER_NEPER = 10.0 / math.log(10.0)  # 10·log10(x) = DB_PER_NEPER · ln x


def gamma_quantile_from_exp(a: float, e: np.ndarray) -> np.ndarray:
    """x with P(a, x) = 1 − exp(−e): the Gamma(a, 1) variate coupled to the Exp(1) variate e.

    By the lower quantile P⁻¹(a, 1 − e^{−e}) where e ≤ 1 and the upper one Q⁻¹(a, e^{−e}) where
    e > 1, so that both tails keep full relative precision.
    """
    e = np.asarray(e, dtype=np.float64)
    upper = e > 1.0
    return np.where(
        upper, special.gammainccinv(a, np.exp(-e)), special.gammaincinv(a, -np.expm1(-e))
    )


_FINE = 2**18  # points of the lookup grid: 3.5e-4 neper apart
_SCALE = (_FINE - 1) / (_Y1 - _Y0)  # lookup grid points per neper
_OFFSET = (
    0.5 - _Y0 * _SCALE
)  # ln e ↦ its fractional grid index + ½, so truncation rounds to nearest


@dataclass(frozen=True)
class NakagamiTable:
    """LoS − NLoS gain in dB, 10·log10(F_Γ⁻¹(1 − e^{−e}) / m) − 10·log10(e), against ln e.

    Looked up at the nearest of `_FINE` points: the gain changes by at most 4.4 dB per neper, so
    rounding errs by < 8e-4 dB, and the points themselves (float64 interpolation of the exact
    quantile on `_N` points) by < 1e-4 dB; the LoS gain's own spread at m = 10 is 1.4 dB.
    """

    m: float
    values_db: np.ndarray  # [_FINE] float32 at ln e = _Y0 + i / _SCALE

    def los_delta_db(self, ln_e: np.ndarray, clamp: bool = True) -> np.ndarray:
        """LoS gain − NLoS gain in dB for draws given as ln e (any shape, float32 in and out).

        `clamp=False` skips the clamp into the grid, for callers whose ln e lies in [−87, 4].
        """
        f = ln_e.dtype.type
        t = ln_e * f(_SCALE)
        t += f(_OFFSET)
        if clamp:
            np.maximum(t, f(0.0), out=t)
            np.minimum(t, f(_FINE - 1), out=t)
        return self.values_db[t.astype(np.intp)]


@functools.lru_cache(maxsize=16)
def nakagami_table(m: float) -> NakagamiTable:
    """The table for shape m (computed once per process and m)."""
    y = np.linspace(_Y0, _Y1, _N)  # the exact quantile on a coarse grid ...
    db = DB_PER_NEPER * (np.log(gamma_quantile_from_exp(m, np.exp(y)) / m) - y)
    values = np.interp(_Y0 + np.arange(_FINE) / _SCALE, y, db).astype(
        np.float32
    )  # ... and on the fine
    values.flags.writeable = False
    return NakagamiTable(m, values)


def fading_db_from_log(
    ln_e: np.ndarray, m: float, clamp: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """(NLoS gain, LoS − NLoS gain) in dB from ln e of one Exp(1) draw e per link:
    10·log10(e) and 10·log10(F_Γ⁻¹(1 − e^{−e}) / m) − 10·log10(e). The dtype follows the
    input (float32 in the env)."""
    return ln_e * ln_e.dtype.type(DB_PER_NEPER), nakagami_table(float(m)).los_delta_db(ln_e, clamp)


def fading_db(exp_draw: np.ndarray, m: float) -> tuple[np.ndarray, np.ndarray]:
    """`fading_db_from_log` of draws e > 0."""
    return fading_db_from_log(np.log(exp_draw), m)
