"""Nakagami-m by inversion: the coupled quantile and the float32 table."""

import math

import numpy as np
import pytest
from scipy import special

from uavbs.sim.fading import fading_db, gamma_quantile_from_exp


def erlang_cdf(m: int, x: float) -> float:
    """Closed form for integer shape: P(m, x) = 1 − e^{−x} Σ_{j<m} x^j / j!."""
    return 1.0 - math.exp(-x) * math.fsum(x**j / math.factorial(j) for j in range(m))


@pytest.mark.parametrize("m", [1, 3, 10])
@pytest.mark.parametrize("e", [1e-2, 0.3, 1.0, 2.0, 9.0])
def test_quantile_matches_the_erlang_closed_form(m, e):
    x = float(gamma_quantile_from_exp(float(m), np.array([e]))[0])
    assert erlang_cdf(m, x) == pytest.approx(-math.expm1(-e), rel=1e-10)


@pytest.mark.parametrize("m", [0.5, 1.0, 3.7, 10.0, 50.0])
def test_quantile_inverts_the_cdf_in_both_tails(m):
    e = np.geomspace(1e-30, 40.0, 400)
    x = gamma_quantile_from_exp(m, e)
    lower = e <= 1.0
    np.testing.assert_allclose(
        np.log(special.gammainc(m, x[lower])), np.log(-np.expm1(-e[lower])), rtol=1e-9
    )
    np.testing.assert_allclose(np.log(special.gammaincc(m, x[~lower])), -e[~lower], rtol=1e-9)
    assert np.all(np.diff(x) > 0)  # the coupling is monotone
    if m == 1.0:
        np.testing.assert_allclose(x, e, rtol=1e-10)  # Gamma(1) is Exp(1) itself


@pytest.mark.parametrize("m", [0.5, 3.7, 10.0])
def test_float32_table_is_within_1e3_db_of_the_exact_quantile(m):
    e = np.random.default_rng(0).standard_exponential(50_000).astype(np.float32)
    e = np.concatenate([e, np.float32([1e-30, 1e-8, 30.0])])
    nlos_db, delta_db = fading_db(e, m)
    assert nlos_db.dtype == np.float32
    exact_los_db = 10 * np.log10(gamma_quantile_from_exp(m, e.astype(np.float64)) / m)
    np.testing.assert_allclose(nlos_db, 10 * np.log10(e.astype(np.float64)), atol=2e-5)
    err = np.abs(nlos_db + delta_db - exact_los_db)
    assert np.max(err) < 1e-3 and np.mean(err) < 3e-4  # nearest of 2¹⁸ points: 3.5e-4 neper apart


def test_los_gain_is_unit_mean_gamma_distributed():
    # Kolmogorov–Smirnov against the Erlang(10) CDF, plus mean 1 and variance 1/m.
    m, n = 10, 200_000
    e = np.random.default_rng(1).standard_exponential(n).astype(np.float32)
    nlos_db, delta_db = fading_db(e, float(m))
    x = np.sort(10 ** ((nlos_db + delta_db).astype(np.float64) / 10))
    assert x.mean() == pytest.approx(1.0, abs=4 * math.sqrt(1 / m / n))
    assert x.var() == pytest.approx(1 / m, rel=0.02)
    y = m * x
    cdf = 1 - np.exp(-y) * sum(y**j / math.factorial(j) for j in range(m))
    ks = np.max(np.maximum(np.arange(1, n + 1) / n - cdf, cdf - np.arange(n) / n))
    assert ks < 1.63 / math.sqrt(n)  # the 1% critical value
