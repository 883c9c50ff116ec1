"""The RSS Bayes filter: its profile against the env's own draws, its update against brute force,
the geofence, the env's belief observation and the filter navigator's behaviour."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from uavbs.config import EnvConfig
from uavbs.sim.belief import BeliefFilter, profile_for, rss_profile
from uavbs.sim.calibration import campaign, fit_profile
from uavbs.sim.env import UAVBSVectorEnv
from uavbs.sim.policies import velocity_to_action


def hover_rss(cfg: EnvConfig, r: float, h: float, envs: int = 400, slots: int = 25) -> np.ndarray:
    """Slot means of the normalised RSS from the env itself, hovering r from the centre at h."""
    env = UAVBSVectorEnv(envs, config=cfg)
    cx, cy = cfg.cluster_center
    pos = np.array([cx - r / np.sqrt(2), cy - r / np.sqrt(2), h])
    env.reset(seed=11, options={"uav_position": pos})
    hover = velocity_to_action(np.zeros((envs, 3)), cfg)
    return np.concatenate([env.step(hover)[0][:, : cfg.num_users].mean(1) for _ in range(slots)])


@pytest.mark.parametrize("radio", ["high-rise", "suburban"])
def test_profile_matches_the_envs_own_rss(radio):
    cfg = EnvConfig(radio=radio)
    profile = rss_profile(cfg, 4000.0)
    for r, h in [(0.0, 150.0), (150.0, 150.0), (600.0, 40.0), (2500.0, 100.0)]:
        y = hover_rss(cfg, r, h)
        mu, inv_sd, log_sd = profile.lookup(np.array([[r]], np.float32), np.array([h]))
        assert mu[0, 0] * 30 == pytest.approx(y.mean() * 30, abs=0.6), (r, h)  # dB
        assert 1 / inv_sd[0, 0] == pytest.approx(y.std(), rel=0.1), (r, h)
        assert np.exp(log_sd[0, 0]) == pytest.approx(1 / inv_sd[0, 0], rel=1e-5)


def test_update_is_the_product_of_gaussian_likelihoods_and_the_geofence_masks():
    cfg = EnvConfig(belief_cell=500.0)
    f = BeliefFilter(cfg, 1)
    start = np.array([[-1000.0, 200.0, 150.0]])
    f.reset(np.array([0]), start)
    path = [start, np.array([[-400.0, 700.0, 100.0]]), np.array([[0.0, 1200.0, 60.0]])]
    ys = [-1.2, -1.0, -0.7]
    brute = np.zeros(f.cells.shape[1])
    for uav, y in zip(path, ys, strict=True):
        f.update(slice(None), uav, np.array([y]), np.zeros((1, 2), np.int8))
        own = uav[0, :2] - start[0, :2]
        for c in range(f.cells.shape[1]):
            r = np.hypot(*(f.cells[:, c] - own))
            mu, inv_sd, log_sd = f.profile.lookup(np.array([[r]], np.float32), uav[:, 2])
            brute[c] += -0.5 * ((y - mu[0, 0]) * inv_sd[0, 0]) ** 2 - log_sd[0, 0]
    brute -= brute.max()
    np.testing.assert_allclose(f.log_post[0], brute, atol=2e-3)
    w = np.exp(brute) / np.exp(brute).sum()  # the summary: the posterior's mean and spread
    mean = f.cells @ w
    spread = np.sqrt(((f.cells - mean[:, None]) ** 2 @ w).sum())
    here = path[-1][0, :2] - start[0, :2]
    want = np.array([*(mean - here), spread]) / cfg.area_half_width
    np.testing.assert_allclose(f.summary(path[-1])[0], want, atol=1e-4)
    # stopped at the +x wall 1000 m east of where it began: the cluster is not farther east,
    # nor more than the square's width (4000 m) west of the wall
    f.update(slice(None), np.array([[2000.0, 200.0, 150.0]]), np.array([-1.0]), np.array([[1, 0]]))
    alive = f.log_post[0] > -1e29
    assert alive.any()
    assert f.cells[0, alive].max() <= 3000.0 and f.cells[0, alive].min() >= 3000.0 - 4000.0
    assert (f.summary(np.array([[2000.0, 200.0, 150.0]]))[:, 0] <= 0).all()  # west of the UAV


def test_belief_observation_layout_reset_and_checkpoint():
    kw = dict(history=4, critic_position=True, observe_belief=True)
    env = UAVBSVectorEnv(3, **kw)
    assert env.policy_observation_size == 4 * 10 + 3 + 3
    obs, _ = env.reset(seed=5)
    belief = obs[:, 43:46]
    assert np.abs(belief[:, :2]).max() < 0.05  # no idea yet: the estimate is where it starts
    assert (belief[:, 2] > 1.0).all()  # and the spread is of the square's size

    def cells_in_play(log_post):  # 1 / Σ w², the posterior's effective number of cells
        w = np.exp(log_post - log_post.max(1, keepdims=True))
        w /= w.sum(1, keepdims=True)
        return 1 / (w**2).sum(1)

    before = cells_in_play(env.belief.log_post)
    for _ in range(30):
        env.step(np.zeros((3, 3)))
    assert (cells_in_play(env.belief.log_post) < 0.5 * before).all()  # 30 slots of RSS narrow it
    saved = env.state_dict()
    twin = UAVBSVectorEnv(3, **kw)
    twin.reset(seed=99)
    twin.load_state_dict(saved)
    a = np.full((3, 3), 0.3)
    np.testing.assert_array_equal(env.step(a)[0], twin.step(a)[0])
    env.reset(options={"reset_mask": np.array([True, False, False])})
    np.testing.assert_array_equal(env.belief.start[0], env.state.uav[0, :2])
    assert env.belief.log_post[0].min() > env.belief.log_post[1].min()  # row 0 begins afresh


def test_the_mode_picks_a_side_of_the_ring_the_mean_sits_in_the_middle_of():
    # a UAV hovering where it began: the RSS gives a distance, not a direction, so the posterior
    # is a ring round the start; its mean is the start, its most likely cell lies on the ring
    kw = dict(history=2, observe_belief=True, belief_mode=True, cluster_center=(1500.0, 1500.0))
    env = UAVBSVectorEnv(4, **kw, start=(-1500.0, -1500.0, 100.0))
    assert env.policy_observation_size == 2 * 10 + 3 + 3 + 2
    obs, _ = env.reset(seed=3)
    for _ in range(40):
        obs, *_ = env.step(np.tile([0.0, 0.0, -1.0], (4, 1)))  # straight up: x, y stay
    f, L = env.belief, env.cfg.area_half_width
    here = env.state.uav[:, :2] - f.start
    want = f.cells[:, f.log_post.argmax(1)].T - here
    np.testing.assert_allclose(obs[:, 26:28], want / L, atol=1e-6)  # after the mean and spread
    distance = np.hypot(3000.0, 3000.0)
    assert np.abs(np.hypot(*(want.T)) / distance - 1).max() < 0.35  # on the ring
    assert np.hypot(*obs[:, 23:25].T).max() < 0.4 * distance / L  # the mean: near the start
    with pytest.raises(ValueError, match="belief_mode"):
        EnvConfig(belief_mode=True)


def test_the_heading_to_the_mode_is_a_unit_vector_beyond_a_slots_reach_and_linear_within():
    from uavbs.sim.actions import toward
    from uavbs.sim.belief import mode_heading

    d = np.array([[300.0, -400.0], [0.0, 100.0], [30.0, 40.0], [0.0, 0.0], [-1e4, 0.0]])
    want = [[0.6, -0.8], [0.0, 1.0], [0.3, 0.4], [0.0, 0.0], [-1.0, 0.0]]  # |d| 500, 100, 50, 0
    np.testing.assert_allclose(mode_heading(d, 100.0), want)
    np.testing.assert_allclose(mode_heading(d, 250.0)[:3], [[0.6, -0.8], [0.0, 0.4], [0.12, 0.16]])
    kw = dict(history=2, observe_belief=True, belief_mode=True, belief_heading=True)
    env = UAVBSVectorEnv(3, **kw, cluster_center=(1500.0, 1500.0), v_max=50.0, dt=2.0)
    assert env.policy_observation_size == 2 * 10 + 3 + 3 + 2 + 2
    obs, _ = env.reset(seed=5)
    for _ in range(5):
        obs, *_ = env.step(np.tile([0.3, 0.2, 0.0], (3, 1)))
    offset = env.belief.mode_offset(env.state.uav)  # after the mode (x, y) comes its heading
    np.testing.assert_allclose(obs[:, 26:28], offset / env.cfg.area_half_width, atol=1e-6)
    np.testing.assert_allclose(obs[:, 28:30], mode_heading(offset, 100.0), atol=1e-6)
    velocity = toward(offset, env.state.uav[:, 2], env.cfg)[:, :2]  # the filter policy's
    np.testing.assert_allclose(obs[:, 28:30], velocity / 50.0, atol=1e-6)
    with pytest.raises(ValueError, match="belief_heading"):
        EnvConfig(belief_heading=True)


@pytest.mark.parametrize("squash", ["radial", "tanh", "none", "clip"])
def test_the_heading_as_an_action_is_what_the_squash_turns_into_the_heading(squash):
    from uavbs.sim.actions import clip_squash, radial_squash, unsquash_heading
    from uavbs.sim.belief import mode_heading

    u = np.array([[0.6, -0.8], [0.0, 0.5], [0.0, 0.0], [0.03, 0.04], [-0.3, 0.2]])
    raw = unsquash_heading(u, squash)
    full = np.vstack([raw.T, np.zeros(len(u))])  # [3, B] with a zero altitude action
    back = {
        "radial": lambda a: radial_squash(a, 2),
        "tanh": np.tanh,
        "none": lambda a: a,
        "clip": lambda a: clip_squash(a, 2),
    }[squash]
    cap = math.tanh(3.0)
    want = {
        "radial": u * np.minimum(1.0, cap / np.maximum(np.hypot(*u.T), 1e-12))[:, None],
        "tanh": np.clip(u, -cap, cap),
        "none": u,
        "clip": u * np.minimum(1.0, (1 - 1e-9) / np.maximum(np.hypot(*u.T), 1e-12))[:, None],
    }[squash]
    np.testing.assert_allclose(back(full)[:2].T, want, atol=1e-12)
    if squash == "radial":  # closed form: atanh of the length along the heading, capped at 3
        np.testing.assert_allclose(raw[0], [0.6 * 3.0, -0.8 * 3.0])
        np.testing.assert_allclose(raw[1], [0.0, math.atanh(0.5)])
    kw = dict(history=2, observe_belief=True, belief_mode=True, belief_heading=True)
    env = UAVBSVectorEnv(
        3,
        **kw,
        belief_heading_scale="action",
        squash=squash,
        action_map="altitude",
        cluster_center=(1500.0, 1500.0),
    )
    obs, _ = env.reset(seed=5)
    for _ in range(3):
        obs, *_ = env.step(np.tile([0.3, 0.2, 0.0], (3, 1)))
    heading = mode_heading(env.belief.mode_offset(env.state.uav), 100.0)
    np.testing.assert_allclose(obs[:, 28:30], unsquash_heading(heading, squash), atol=1e-5)
    with pytest.raises(ValueError, match="belief_heading_scale"):
        EnvConfig(observe_belief=True, belief_heading_scale="action")


@pytest.mark.slow
@pytest.mark.parametrize("profile", ["model-based", "calibrated"])
def test_the_filter_navigator_finds_the_cluster_from_rss_in_high_rise(profile):
    from uavbs.system.evaluation import evaluate_reference, summarise

    cfg = EnvConfig(radio="high-rise")
    s = summarise(
        evaluate_reference(f"Bayes filter (RSS only, {profile})", cfg, 20, 123).to_pandas()
    )
    assert s["near_at_end"] >= 0.8 and s["delta_r"] > 0.8, s


def test_fit_profile_recovers_a_known_profile():
    cfg = EnvConfig()
    rng = np.random.default_rng(0)
    n = 400_000
    r, h = rng.uniform(0, 3000, n), rng.uniform(cfg.h_min, cfg.h_max, n)
    h = cfg.h_min + np.rint((h - cfg.h_min) / (110 / 7)) * (110 / 7)  # on the tabulated heights

    def mu(r, h):
        return -0.5 - 0.3 * np.log1p(r / 100) + h / 1000

    def sd(r):
        return 0.1 + r / 10_000

    y = mu(r, h) + sd(r) * rng.standard_normal(n)
    p = fit_profile(r, h, y, cfg, 4000.0)
    radii = np.array([100.0, 500.0, 1500.0, 2900.0])
    ir = (radii / 10).astype(int)
    for j, hj in enumerate(p.heights):
        np.testing.assert_allclose(p.mean[j, ir], mu(radii, hj), atol=0.04)
        np.testing.assert_allclose(p.std[j, ir], sd(radii), rtol=0.15)
    assert p.mean[0, -1] == p.mean[0, 350]  # beyond the data (3000 m) the last window holds


@pytest.mark.slow
@pytest.mark.parametrize("radio", ["high-rise", "suburban"])
def test_a_calibration_campaign_measures_the_models_profile(radio):
    cfg = EnvConfig(radio=radio, belief_calibration_steps=500_000)
    r, h, y = campaign(cfg, cfg.belief_calibration_steps)
    assert len(r) == 500_000 and r.min() < 20 and r.max() > 4000  # every radius is flown
    measured, model = fit_profile(r, h, y, cfg, 4000.0), rss_profile(cfg, 4000.0)
    gap = np.abs(measured.mean - model.mean) * 30  # dB
    assert gap.mean() < 0.6 and gap.max() < 4.0, (gap.mean(), gap.max())
    assert 0.9 < np.median(measured.std / model.std) < 1.1
    assert profile_for(cfg, 4000.0) is profile_for(cfg, 4000.0)  # once per process and world


def test_the_profile_is_computed_once_for_fields_that_do_not_change_the_rss(monkeypatch):
    # a change of start, episode length or reward triggered a new 2 M-slot campaign
    from uavbs.sim import belief, calibration

    calls = []
    monkeypatch.setattr(belief, "_PROFILES", {})
    monkeypatch.setattr(
        calibration,
        "calibrated_profile",
        lambda cfg, r: calls.append(cfg) or belief.rss_profile(cfg, r),
    )
    base = EnvConfig(belief_profile="calibrated")
    for change in (
        {},
        {"start": (0.0, 0.0, 100.0)},
        {"max_steps": 100},
        {"reward": "r2"},
        {"belief_cell": 50.0},
        {"cluster_center": "random"},  # one profile for every placement
        {"cluster_center": (-900.0, 300.0)},
    ):
        belief.profile_for(base.model_copy(update=change), 6000.0)
    assert len(calls) == 1
    belief.profile_for(base.model_copy(update={"radio": "suburban"}), 6000.0)
    assert len(calls) == 2  # the radio does change it


def test_a_measured_profile_is_kept_on_disk_and_read_back_bit_for_bit(monkeypatch, tmp_path):
    from uavbs.sim import calibration

    monkeypatch.setenv("UAVBS_CACHE_DIR", str(tmp_path))
    cfg = EnvConfig(belief_profile="calibrated", belief_calibration_steps=20_000)
    path = calibration.profile_path(cfg, 6000.0)
    assert path.parent == tmp_path / "profiles" and not path.exists()
    measured = calibration.calibrated_profile(cfg, 6000.0)
    assert path.is_file() and not list(path.parent.glob("*.tmp"))  # no temp file left
    path.write_bytes(b"half a file")  # unreadable: measured again, and kept again
    with pytest.warns(UserWarning, match="unreadable"):
        again = calibration.calibrated_profile(cfg, 6000.0)
    assert again.digest() == measured.digest()

    def no_campaign(*args):
        raise AssertionError("measured again although the profile is kept")

    monkeypatch.setattr(calibration, "campaign", no_campaign)
    kept = calibration.calibrated_profile(cfg, 6000.0)
    for a, b in zip(kept, measured, strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    # a field that does not change the RSS names the same file; another world, another count of
    # steps or other code another one
    assert calibration.profile_path(cfg.model_copy(update={"start": (0, 0, 100.0)}), 6000.0) == path
    others = [
        calibration.profile_path(cfg.model_copy(update={"radio": "suburban"}), 6000.0),
        calibration.profile_path(
            cfg.model_copy(update={"belief_calibration_steps": 30_000}), 6000.0
        ),
    ]
    monkeypatch.setattr(calibration, "_code_digest", lambda: "edited")
    others.append(calibration.profile_path(cfg, 6000.0))
    assert len({path, *others}) == 4
    monkeypatch.setenv("UAVBS_CACHE_DIR", "")
    assert calibration.profile_path(cfg, 6000.0) is None


MEASURE_ONCE = """
import sys, time
from uavbs.config import EnvConfig
from uavbs.sim import calibration

real = calibration.campaign


def counted(cfg, steps):
    with open(sys.argv[1], "a") as f:
        f.write("x")
    time.sleep(2.0)  # long enough that both processes want the profile while it is measured
    return real(cfg, steps)


calibration.campaign = counted
cfg = EnvConfig(belief_profile="calibrated", belief_calibration_steps=20_000)
print(calibration.calibrated_profile(cfg, 6000.0).digest())
"""


def test_processes_that_want_one_profile_at_once_measure_it_once(tmp_path):
    count = tmp_path / "campaigns"
    env = {**os.environ, "UAVBS_CACHE_DIR": str(tmp_path / "cache")}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", MEASURE_ONCE, str(count)],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    digests = [p.communicate(timeout=120)[0].strip() for p in procs]
    assert [p.returncode for p in procs] == [0, 0]
    assert count.read_text() == "x"  # one campaign; the other process read what it kept
    assert digests[0] == digests[1] != ""


def test_the_filter_learns_of_a_wall_only_when_it_stops_a_move():
    # a start exactly on the boundary ruled out 75% of the cells at t = 0, as if the UAV knew
    # its position; a start 10 m inside ruled out none
    def belief_after(start, actions):
        env = UAVBSVectorEnv(1, observe_belief=True, start=start, user_speed=0.0)
        obs, _ = env.reset(seed=3)
        for a in actions:
            obs, *_ = env.step(np.array([a]))
        return obs[0, -3:], env

    on_wall, _ = belief_after((-2000.0, -2000.0, 100.0), [])
    inside, _ = belief_after((-1990.0, -1990.0, 100.0), [])
    np.testing.assert_allclose(on_wall, inside, atol=0.05)  # the same knowledge at t = 0
    west = [-1.0 + 2 * 1.0, 2 * 0.5 - 1, 0.0]  # full speed, azimuth π (due west), level
    _, env = belief_after((-1990.0, 0.0, 100.0), [west])
    assert env.state.wall[0].tolist() == [-1, 0]  # the move was stopped at the west wall
    alive = env.belief.log_post[0] > -1e29
    assert (env.belief.cells[0, alive] >= -10.0 - 1e-3).all()  # no cluster west of the wall
