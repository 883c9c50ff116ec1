"""The radio model against hand-computed values of spec §2 and closed-form statistics."""

import math

import numpy as np
import pytest

from uavbs.sim.radio import (
    RADIO_TABLE,
    ChannelDraws,
    RadioParams,
    antenna_gain,
    draw_channel,
    elevation_deg,
    evaluate_links,
    free_space_loss,
    in_main_lobe,
    los_elevation_threshold,
    los_probability,
    received_power,
    shadowing_std,
)

# p_L at θ = 10°, 45°, 80° for each radio, computed by hand from 1/(1+φ·exp(−ψ(θ−φ))).
HAND_PL = {
    "high-rise": (0.009169, 0.132077, 0.714488),
    "dense-urban": (0.061783, 0.755774, 0.993170),
    "urban": (0.099714, 0.967692, 0.999877),
    "suburban": (0.649412, 1.0, 1.0),
}


@pytest.mark.parametrize("name", list(RADIO_TABLE))
def test_los_probability_hand_values(name):
    p = RadioParams.from_name(name)
    got = los_probability(np.array([10.0, 45.0, 80.0]), p.phi, p.psi)
    np.testing.assert_allclose(got, HAND_PL[name], atol=2e-6)


def test_elevation_is_degrees_not_radians():
    # H = r gives 45°; the radians bug would feed 0.785 into p_L and get 0.0044 for high-rise.
    theta = elevation_deg(np.array(100.0), np.array(100.0))
    assert theta == pytest.approx(45.0)
    p = RadioParams.from_name("high-rise")
    assert los_probability(theta, p.phi, p.psi) == pytest.approx(0.132077, abs=1e-6)
    assert elevation_deg(np.array(50.0), np.array(0.0)) == pytest.approx(90.0)


def test_main_lobe_boundary_and_gain_ratio():
    w = math.pi / 3  # edge at elevation 60°: H / r > tan 60° = 1.7320508
    h = np.array([100.0, 100.0, 100.0])
    r = np.array([57.0, 57.8, 58.0])  # 60.31°, 59.97°, 59.89°
    assert in_main_lobe(h, r, w).tolist() == [True, False, False]
    p = RadioParams.from_name("urban")
    assert p.main_gain == pytest.approx(2.6 / w**2) == pytest.approx(2.370916, abs=1e-6)
    g = antenna_gain(h, r, p)
    assert g[0] / g[1] == pytest.approx(100.0)


def test_free_space_loss_and_shadowing():
    # 20·log10(4π·2e9·1000/c) = 98.4684 dB at 1 km, 2 GHz; +6.02 dB per doubling.
    assert 10 * math.log10(free_space_loss(np.array(1000.0), 2e9)) == pytest.approx(
        98.46838, abs=1e-4
    )
    assert 10 * math.log10(free_space_loss(np.array(2000.0), 2e9)) == pytest.approx(
        104.48898, abs=1e-4
    )
    assert shadowing_std(np.array(30.0), 7.37, 0.03) == pytest.approx(7.37 * math.exp(-0.9))


def test_unknown_radio_lists_valid_names():
    with pytest.raises(ValueError, match="suburban"):
        RadioParams.from_name("rural")


def test_fading_and_excess_loss_moments():
    rng = np.random.default_rng(1)
    n = 400_000
    p = RadioParams.from_name("dense-urban")
    d = draw_channel(rng, (n,), p)
    # Nakagami-m power Gamma(m, 1/m) and Rayleigh power Exp(1): unit mean, var 1/m and 1.
    nakagami = 10 ** ((d.fade_up_db + d.fade_up_los_delta_db) / 10)
    rayleigh = 10 ** (d.fade_down_db / 10)
    assert np.mean(nakagami) == pytest.approx(1.0, abs=4 * math.sqrt(0.1 / n))
    assert np.var(nakagami) == pytest.approx(0.1, rel=0.02)
    assert np.mean(rayleigh) == pytest.approx(1.0, abs=4 / math.sqrt(n))
    assert np.var(rayleigh) == pytest.approx(1.0, rel=0.03)
    # The excess loss in dB has mean μ_ξ: force LoS (threshold −∞) and NLoS (+∞) and read U back.
    h, r = np.array(100.0), np.array(300.0)
    theta = elevation_deg(h, r)
    zeros = np.zeros(n)
    for thr, mu, a, c in (
        (-np.inf, p.mu_los, p.a_los, p.c_los),
        (np.inf, p.mu_nlos, p.a_nlos, p.c_nlos),
    ):
        draws = ChannelDraws(np.full(n, thr), d.z_shadow, zeros, zeros, zeros, zeros)  # 0 dB fades
        links = evaluate_links(p, h, r, draws, num_users=1)
        assert links.los.all() == (thr < 0)
        fspl_db = 10 * np.log10(free_space_loss(np.sqrt(h**2 + r**2), p.carrier_frequency))
        gain_db = 10 * np.log10(antenna_gain(h, r, p))
        excess = gain_db - fspl_db + 10 * np.log10(p.user_power / p.noise_w) - links.snr_db
        sigma = a * math.exp(-c * theta)
        assert excess.mean() == pytest.approx(mu, abs=4 * sigma / math.sqrt(n))
        assert excess.std() == pytest.approx(sigma, rel=0.01)


@pytest.mark.parametrize("name", list(RADIO_TABLE))
def test_los_threshold_inverts_p_los(name):
    # LoS iff u < p_L(θ) iff θ > p_L⁻¹(u): compare against p_L itself on a grid of (u, θ).
    p = RadioParams.from_name(name)
    u = np.random.default_rng(4).random((2000, 1))
    theta = np.linspace(0.0, 90.0, 181)[None, :]
    direct = u < los_probability(theta, p.phi, p.psi)
    thr = los_elevation_threshold(p, u)
    via_threshold = np.radians(theta) > thr
    assert (direct != via_threshold).mean() < 1e-4  # only float ties at the boundary
    assert los_elevation_threshold(p, np.array(0.0)) == -np.inf  # u = 0: always LoS


def test_links_match_the_linear_formulas():
    # The dB-domain fast path equals rss = P·G·h/(FSPL·χ) and R = (1/K)·log2(1 + (P/K)·G·h/(FSPL·χ·σ²)).
    rng = np.random.default_rng(2)
    p = RadioParams.from_name("high-rise")
    k = 10
    h = rng.uniform(40, 150, (50, 1))
    r = rng.uniform(0, 3000, (50, k))
    d = draw_channel(rng, (50, k), p)
    links = evaluate_links(p, h, r, d)
    los = links.los
    theta = elevation_deg(h, r)
    excess = (
        np.where(los, p.mu_los, p.mu_nlos)
        + shadowing_std(theta, np.where(los, p.a_los, p.a_nlos), np.where(los, p.c_los, p.c_nlos))
        * d.z_shadow
    )
    fspl = free_space_loss(np.sqrt(h**2 + r**2), p.carrier_frequency)
    gain = antenna_gain(h, r, p)
    np.testing.assert_array_equal(los, np.radians(theta) > d.los_elevation)
    up = 10 ** ((d.fade_up_db + np.where(los, d.fade_up_los_delta_db, 0.0)) / 10)
    down = 10 ** ((d.fade_down_db + np.where(los, d.fade_down_los_delta_db, 0.0)) / 10)
    np.testing.assert_allclose(
        links.rss, received_power(p.user_power, gain, up, fspl, excess), rtol=1e-9
    )
    rx = received_power(p.uav_power / k, gain, down, fspl, excess)
    np.testing.assert_allclose(links.rate, np.log2(1 + rx / p.noise_w) / k, rtol=1e-9)
    np.testing.assert_allclose(links.snr_db, 10 * np.log10(links.rss / p.noise_w), rtol=1e-9)


def test_float32_path_agrees_with_float64():
    rng = np.random.default_rng(3)
    p = RadioParams.from_name("suburban")
    h = rng.uniform(40, 150, (64, 1))
    r = rng.uniform(0, 3000, (64, 10))
    d = draw_channel(rng, (64, 10), p)
    d32 = ChannelDraws(*(x.astype(np.float32) for x in d))
    a = evaluate_links(p, h, r, d)
    b = evaluate_links(p, h.astype(np.float32), r.astype(np.float32), d32)
    assert b.snr_db.dtype == np.float32
    np.testing.assert_allclose(b.snr_db, a.snr_db, atol=2e-3)
    np.testing.assert_allclose(b.rate, a.rate, rtol=1e-3, atol=1e-6)
