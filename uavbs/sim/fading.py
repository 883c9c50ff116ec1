"""Nakagami-m fading by inversion, coupled to the Rayleigh (exponential) draw (SPEC §2).

The small-scale power gain is Gamma(m, 1/m) under LoS and Exp(1) under NLoS. Each link
draws one Exp(1) variate `e`; the NLoS gain is `e` itself and the LoS gain is the Gamma
variate with the same CDF value, `X = F_Γ⁻¹(1 − exp(−e)) / m` (the inversion method: `X`
is exactly Gamma(m, 1/m) distributed because `1 − exp(−e)` is uniform). One draw instead
of two keeps the agent and the heuristic, which may differ in LoS state, on common random
numbers, and it replaces numpy's per-element Gamma sampler (~23 ns here, the single
largest cost of an env step) by a table lookup of a few vectorised operations.

The quantile is computed once per `m` in float64 (series and continued fraction for the
regularised incomplete gamma, Newton on ln x) and tabulated in dB against `ln e`, where it
is smooth and, in both tails, asymptotically linear; the lookup at the nearest point of a
fine grid errs by < 1e-3 dB (tested), three orders below the LoS gain's own spread.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

# Grid in y = ln e. float32 Exp(1) draws are ≥ 1.2e-38 (clamped) and essentially < 50,
# so [-88, 4] covers every value a draw can take; beyond it the value is clamped.
_Y0, _Y1, _N = -88.0, 4.0, 8192
DB_PER_NEPER = 10.0 / math.log(10.0)  # 10·log10(x) = DB_PER_NEPER · ln x


def log_regularized_gamma(a: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ln P(a, x), ln Q(a, x)) with P = γ(a, x)/Γ(a) and Q = 1 − P, for x > 0, float64.

    P by its series e^{−x} x^a / Γ(a+1) · Σ_n x^n / ((a+1)…(a+n)) where x < a + 1, and Q by
    its continued fraction (modified Lentz) where x ≥ a + 1; the other from 1 − the first.
    """
    x = np.asarray(x, dtype=np.float64)
    lower = x < a + 1.0
    xs = np.where(lower, x, 0.0)
    term = np.full_like(x, 1.0 / a)
    total = term.copy()
    for n in range(1, 10_000):
        term = term * xs / (a + n)
        total += term
        if np.all(term <= total * 1e-16):
            break
    log_p_series = -xs + a * np.log(np.where(lower, x, 1.0)) - math.lgamma(a) + np.log(total)
    xc = np.where(lower, a + 1.0, x)
    tiny = 1e-300
    b = xc + 1.0 - a
    c = np.full_like(x, 1.0 / tiny)
    d = 1.0 / b
    h = d.copy()
    for i in range(1, 10_000):
        an = -i * (i - a)
        b = b + 2.0
        d = an * d + b
        d = np.where(np.abs(d) < tiny, tiny, d)
        c = b + an / c
        c = np.where(np.abs(c) < tiny, tiny, c)
        d = 1.0 / d
        delta = d * c
        h = h * delta
        if np.all(np.abs(delta - 1.0) < 4e-15):  # a few ulps: rounding stops it going lower
            break
    log_q_cf = -xc + a * np.log(xc) - math.lgamma(a) + np.log(h)
    with np.errstate(divide="ignore"):  # the branch np.where discards may be log(0)
        log_p = np.where(lower, log_p_series, np.log1p(-np.exp(np.minimum(log_q_cf, -1e-300))))
        log_q = np.where(lower, np.log1p(-np.exp(np.minimum(log_p_series, -1e-300))), log_q_cf)
    return log_p, log_q


def gamma_quantile_from_exp(a: float, e: np.ndarray) -> np.ndarray:
    """x with P(a, x) = 1 − exp(−e): the Gamma(a, 1) variate coupled to the Exp(1) variate e.

    Newton's method on s = ln x, on ln P = ln(1 − e^{−e}) where e ≤ 1 and on ln Q = −e where
    e > 1 (so both tails keep full relative precision); d ln P / ds = x f(x) / P with f the
    Gamma(a, 1) density. Starts from the tails' leading terms, x ≈ (Γ(a+1)·u)^{1/a} and x ≈ a + e.
    """
    e = np.asarray(e, dtype=np.float64)
    upper = e > 1.0
    log_u = np.log(-np.expm1(-e))
    s = np.where(upper, np.log(a + e), (log_u + math.lgamma(a + 1.0)) / a)
    for _ in range(200):
        x = np.exp(s)
        log_p, log_q = log_regularized_gamma(a, x)
        log_density_s = a * s - x - math.lgamma(a)  # density of ln X at s
        g = np.where(upper, log_q + e, log_p - log_u)
        dg = np.where(upper, -np.exp(log_density_s - log_q), np.exp(log_density_s - log_p))
        step = np.clip(g / dg, -1.0, 1.0)
        s = s - step
        if np.max(np.abs(step)) < 1e-11:  # below that, rounding makes Newton flicker
            break
    return np.exp(s)


_FINE = 2**18  # points of the lookup grid: 3.5e-4 neper apart
_SCALE = (_FINE - 1) / (_Y1 - _Y0)  # lookup grid points per neper
_OFFSET = 0.5 - _Y0 * _SCALE  # ln e ↦ its fractional grid index + ½, so truncation rounds to nearest


@dataclass(frozen=True)
class NakagamiTable:
    """LoS − NLoS gain in dB, 10·log10(F_Γ⁻¹(1 − e^{−e}) / m) − 10·log10(e), against ln e.

    Looked up at the nearest of `_FINE` points (three numpy calls per lookup, against eight for
    interpolation): the gain changes by at most 4.4 dB per neper, so rounding to the nearest
    point errs by < 8e-4 dB, and the points themselves (linear interpolation in float64 of the
    exact quantile on a coarser grid of `_N` points) by < 1e-4 dB. For scale: the LoS gain's own
    spread at m = 10 is 1.4 dB and the shadowing's several dB.
    """

    m: float
    values_db: np.ndarray  # [_FINE] float32 at ln e = _Y0 + i / _SCALE

    def los_delta_db(self, ln_e: np.ndarray, clamp: bool = True) -> np.ndarray:
        """LoS gain − NLoS gain in dB for draws given as ln e (any shape, float32 in and out).

        Callers batch ~10 k values per call, where per-call overhead is amortised and
        temporaries stay below malloc's mmap threshold (larger arrays were 2× slower per
        value here). `clamp=False` skips the clamp into the grid, for callers whose ln e
        already lies in [−87, 4].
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
    """The table for shape m (computed once per process and m, ~40 ms)."""
    y = np.linspace(_Y0, _Y1, _N)  # the exact quantile on a coarse grid ...
    db = DB_PER_NEPER * (np.log(gamma_quantile_from_exp(m, np.exp(y)) / m) - y)
    values = np.interp(_Y0 + np.arange(_FINE) / _SCALE, y, db).astype(np.float32)  # ... and on the fine
    values.flags.writeable = False
    return NakagamiTable(m, values)


def fading_db_from_log(ln_e: np.ndarray, m: float, clamp: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(NLoS gain, LoS − NLoS gain) in dB from ln e of one Exp(1) draw e per link:
    10·log10(e) and 10·log10(F_Γ⁻¹(1 − e^{−e}) / m) − 10·log10(e). The dtype follows the
    input (float32 in the env)."""
    return ln_e * ln_e.dtype.type(DB_PER_NEPER), nakagami_table(float(m)).los_delta_db(ln_e, clamp)


def fading_db(exp_draw: np.ndarray, m: float) -> tuple[np.ndarray, np.ndarray]:
    """`fading_db_from_log` of draws e > 0."""
    return fading_db_from_log(np.log(exp_draw), m)
