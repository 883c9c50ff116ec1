"""Nakagami-m by inversion: the incomplete gamma, its quantile and the float32 table."""

import math

import numpy as np
import pytest

from uavbs.sim.fading import fading_db, gamma_quantile_from_exp, log_regularized_gamma


def erlang_log_p_q(m: int, x: float) -> tuple[float, float]:
    """Closed forms for integer shape: Q(m, x) = e^{−x} Σ_{j<m} x^j / j!, P = e^{−x} Σ_{j≥m} x^j / j!."""
    q = math.exp(-x) * math.fsum(x**j / math.factorial(j) for j in range(m))
    p = math.exp(-x) * math.fsum(math.exp(j * math.log(x) - math.lgamma(j + 1)) for j in range(m, m + 400))
    return math.log(p), math.log(q)


@pytest.mark.parametrize("m", [1, 3, 10])
@pytest.mark.parametrize("x", [1e-3, 0.5, 2.0, 9.5, 11.0, 25.0, 60.0])
def test_incomplete_gamma_matches_erlang_closed_form(m, x):
    log_p, log_q = log_regularized_gamma(float(m), np.array([x]))
    want_p, want_q = erlang_log_p_q(m, x)
    assert log_p[0] == pytest.approx(want_p, rel=1e-10, abs=1e-13)
    assert log_q[0] == pytest.approx(want_q, rel=1e-10, abs=1e-13)


def test_incomplete_gamma_half_integer_is_erf():
    x = np.array([1e-4, 0.1, 1.0, 4.0, 20.0])
    log_p, log_q = log_regularized_gamma(0.5, x)
    np.testing.assert_allclose(np.exp(log_p), [math.erf(math.sqrt(v)) for v in x], rtol=1e-12)
    np.testing.assert_allclose(np.exp(log_q), [math.erfc(math.sqrt(v)) for v in x], rtol=1e-10)


@pytest.mark.parametrize("m", [0.5, 1.0, 3.7, 10.0, 50.0])
def test_quantile_inverts_the_cdf_in_both_tails(m):
    e = np.geomspace(1e-30, 40.0, 400)
    x = gamma_quantile_from_exp(m, e)
    log_p, log_q = log_regularized_gamma(m, x)
    lower = e <= 1.0
    np.testing.assert_allclose(log_p[lower], np.log(-np.expm1(-e[lower])), rtol=1e-9)
    np.testing.assert_allclose(log_q[~lower], -e[~lower], rtol=1e-9)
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
