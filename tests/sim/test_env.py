"""The batched UAV-BS env: API, dynamics, telemetry, seeding and the statistics it produces."""

import functools
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import uavbs  # noqa: F401  (registers the env)
from uavbs.config import ConfigError, EnvConfig
from uavbs.sim.env import TELEMETRY_PER_USER, TELEMETRY_SCALARS, UAVBSEnv, UAVBSVectorEnv
from uavbs.sim.radio import (
    RadioParams,
    antenna_gain,
    free_space_loss,
    los_probability,
    shadowing_std,
)

HOVER = np.array([-1.0, 0.0, 0.0])  # speed v_min = 0


def _stats_env(radio, n_envs=500):
    users = np.array(
        [[1500.0 + 40.0 * i, 1500.0] for i in range(-2, 3)]
    )  # r = 0, 40, 80 m from (1500,1500)
    env = UAVBSVectorEnv(n_envs, radio=radio, num_users=5, user_speed=0.0)
    env.reset(seed=11, options={"uav_position": [1420.0, 1500.0, 60.0], "user_positions": users})
    return env, users


def test_registered_with_both_entry_points_and_kwargs():
    env = gym.make("uavbs/UAVBS-v0", radio="suburban", reward="r2", num_users=4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4,)
    vec = gym.make_vec(
        "uavbs/UAVBS-v0",
        num_envs=3,
        vectorization_mode="vector_entry_point",
        history=2,
        observe_position=True,
    )
    assert isinstance(vec.unwrapped, UAVBSVectorEnv)
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (3, 2 * 10 + 3 + 3)


def test_keyword_fields_override_a_given_config_and_are_validated():
    # they were dropped silently beside `config=`
    base = EnvConfig(radio="urban", num_users=4)
    env = UAVBSVectorEnv(2, config=base, radio="suburban")
    assert (env.cfg.radio, env.cfg.num_users) == ("suburban", 4)
    assert UAVBSVectorEnv(2, config=base).cfg is base
    with pytest.raises(ConfigError, match="radio"):
        UAVBSVectorEnv(2, config=base, radio="mars")


def test_check_env_passes():
    check_env(UAVBSEnv(), skip_render_check=True)


def test_info_has_spec_telemetry():
    env = UAVBSVectorEnv(5)
    env.reset(seed=1)
    _, reward, term, trunc, info = env.step(np.zeros((5, 3)))
    for key in TELEMETRY_SCALARS:
        assert info[key].shape == (5,), key
    for key in TELEMETRY_PER_USER:
        assert info[key].shape == (5, 10), key
    np.testing.assert_array_equal(info["reward"], reward)
    np.testing.assert_allclose(
        info["sum_rate"], info["rate"].sum(1, dtype=np.float64), rtol=1e-6
    )  # f32 sums
    assert not term.any() and not trunc.any()


def test_time_limit_is_truncation_with_same_step_autoreset():
    env = UAVBSVectorEnv(2, max_steps=3)
    env.reset(seed=0)
    for t in range(1, 4):
        obs, _, term, trunc, info = env.step(np.zeros((2, 3)))
        assert not term.any()
        assert trunc.all() == (t == 3)
    assert info["_final_obs"].all()
    assert not np.array_equal(info["final_obs"], obs)  # obs is already the next episode's
    assert (env.state.t == 0).all()


@pytest.mark.parametrize(
    "center", [(1500.0, 1500.0), "random", [(-1500.0, -1500.0), (1500.0, 1500.0), (0.0, 1800.0)]]
)
def test_vector_env_equals_single_envs_with_same_seeds(center):
    b, steps = 4, 520  # crosses one truncation (T = 500) and the autoreset
    vec = UAVBSVectorEnv(b, cluster_center=center)
    singles = [UAVBSEnv(cluster_center=center) for _ in range(b)]
    vobs, _ = vec.reset(seed=7)
    sobs = np.stack([e.reset(seed=7 + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(vobs, sobs)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        a = rng.uniform(-1.2, 1.2, (b, 3))
        vobs, vrew, _, vtrunc, vinfo = vec.step(a)
        for i, e in enumerate(singles):
            o, r, _, tr, info = e.step(a[i])
            assert r == vrew[i] and tr == vtrunc[i]
            assert info["delta_r"] == vinfo["delta_r"][i]
            assert info["cluster_x"] == vinfo["cluster_x"][i]
            if tr:
                np.testing.assert_array_equal(o, vinfo["final_obs"][i])
                o, _ = e.reset()
            np.testing.assert_array_equal(o, vobs[i])


def test_same_seed_same_trajectory_and_envs_independent():
    def run(seed):
        env = UAVBSVectorEnv(3)
        env.reset(seed=seed)
        return np.stack([env.step(np.full((3, 3), 0.3))[1] for _ in range(50)])

    a, b = run(5), run(5)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, run(6))
    assert not np.array_equal(a[:, 0], a[:, 1])  # env 0 and env 1 draw different streams


def test_never_leaves_area_or_altitude_band():
    env = UAVBSVectorEnv(64, max_steps=100)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(300):
        _, _, _, _, info = env.step(rng.uniform(-3, 3, (64, 3)))
        assert np.all(np.abs(info["x"]) <= 2000) and np.all(np.abs(info["y"]) <= 2000)
        assert np.all((info["h"] >= 40) & (info["h"] <= 150))
        assert np.all(
            np.hypot(env.state.users[..., 0] - 1500, env.state.users[..., 1] - 1500) <= 100 + 1e-9
        )


def test_action_mapping_and_penalties():
    env = UAVBSVectorEnv(1, start=(0.0, 0.0, 100.0), reward="r2")
    env.reset(seed=0)
    # speed a0 = 0 -> 50 m/s, azimuth a1 = -0.5 -> π/2 (+y), polar a2 = 0 -> π/2 (horizontal)
    _, _, _, _, info = env.step(np.array([[0.0, -0.5, 0.0]]))
    assert info["speed"][0] == pytest.approx(50.0)
    assert (info["x"][0], info["y"][0], info["h"][0]) == pytest.approx((0.0, 50.0, 100.0), abs=1e-9)
    # overshoot: |1.5| − 1 on speed; 0.2 + 0.3 on the angles; straight up (polar 0) from h = 100
    _, reward, _, _, info = env.step(np.array([[1.5, -1.2, -1.3]]))
    assert info["speed_violation"][0] == pytest.approx(0.5)
    assert info["angle_violation"][0] == pytest.approx(0.5)
    assert info["h"][0] == 150.0  # 100 m/s up, clipped at H_max after 50 m
    assert info["boundary_violation"][0] == pytest.approx(50.0 / 100.0)
    s = info["sum_rate"][0] + 0.01 * (info["rss_dbm"][0] + 170.0).sum()
    assert reward[0] == pytest.approx(s - 5 * (0.5 + 0.5 + 0.5))


def test_r1_scales_only_when_violating():
    env = UAVBSVectorEnv(2, start=(0.0, 0.0, 100.0), reward="r1")
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([[0.0, 0.0, 0.0], [1.4, 0.0, 0.0]]))
    s = info["sum_rate"] + 0.01 * (info["rss_dbm"] + 170.0).sum(1)
    assert reward[0] == pytest.approx(s[0])
    assert reward[1] == pytest.approx(0.1 * s[1] - 5 * 0.4)


def test_observation_is_normalised_snr_db():
    env = UAVBSVectorEnv(2)
    env.reset(seed=0)
    obs, _, _, _, info = env.step(np.zeros((2, 3)))
    np.testing.assert_allclose(obs, ((info["rss_dbm"] + 170.0) - 100.0) / 30.0, atol=1e-5)


def test_delta_r_is_one_at_the_heuristic_point():
    users = np.array(
        [[1500 + 60 * math.cos(a), 1500 + 60 * math.sin(a)] for a in np.linspace(0, 6, 10)]
    )
    h = 60 * math.tan(math.pi / 3)  # max_k r_k · tan(π/2 − w/2) = 103.9 m, inside the band
    env = UAVBSVectorEnv(8, user_speed=0.0)
    env.reset(seed=0, options={"uav_position": [1500.0, 1500.0, h], "user_positions": users})
    for _ in range(20):
        _, _, _, _, info = env.step(np.tile(HOVER, (8, 1)))
        np.testing.assert_array_equal(info["delta_r"], 1.0)
        np.testing.assert_allclose(info["h"], h)


@pytest.mark.parametrize(
    "center", ["random", [(-1500.0, -1500.0), (1500.0, 1500.0), (0.0, 1800.0)]]
)
def test_a_new_cluster_every_episode_and_everything_follows_it(center):
    env = UAVBSVectorEnv(400, cluster_center=center, max_steps=3)
    env.reset(seed=5)
    seen = []
    for _ in range(4):  # each step's centre; the third ends the episodes, the fourth is a new one
        *_, info = env.step(np.tile(HOVER, (400, 1)))
        c = np.stack([info["cluster_x"], info["cluster_y"]], 1)
        seen.append(c)
        uav = np.stack([info["x"], info["y"]], 1)
        np.testing.assert_allclose(info["distance"], np.linalg.norm(uav - c, axis=1))
        users = env.state.users - env.state.center[:, None, :]
        assert (np.linalg.norm(users, axis=-1) <= 100.0 + 1e-9).all()  # users in their cluster
    np.testing.assert_array_equal(seen[0], seen[2])  # fixed within an episode
    assert (seen[3] != seen[2]).any(axis=1).mean() > 0.5  # new after the reset
    allc = np.concatenate(seen)
    if center == "random":
        assert np.abs(allc).max() <= 1900.0 and (allc < -1000).any() and (allc > 1000).any()
    else:
        assert set(map(tuple, allc)) == set(center)


def test_the_heuristic_and_fly_to_follow_the_episodes_cluster():
    from uavbs.sim.policies import FlyToClusterPolicy

    c = np.array([-1200.0, 700.0])
    users = c + np.array([[60 * math.cos(a), 60 * math.sin(a)] for a in np.linspace(0, 6, 10)])
    h = 60 * math.tan(math.pi / 3)
    env = UAVBSVectorEnv(3, user_speed=0.0, cluster_center="random")
    env.reset(
        seed=0,
        options={"uav_position": [*c, h], "user_positions": users, "cluster_center": c},
    )
    _, _, _, _, info = env.step(np.tile(HOVER, (3, 1)))
    np.testing.assert_array_equal(info["delta_r"], 1.0)  # at the heuristic point of this cluster
    env.reset(seed=1, options={"uav_position": [1900.0, -1900.0, 100.0], "cluster_center": c})
    fly = FlyToClusterPolicy()
    for _ in range(60):
        *_, info = env.step(fly.act(None, env))
    assert (info["distance"] < 1.0).all() and (info["delta_r"] > 0.99).all()


def test_reset_options_place_exactly_and_validate():
    env = UAVBSVectorEnv(2, user_speed=0.0, num_users=3)
    users = np.array([[[1450.0, 1500.0], [1500.0, 1550.0], [1500.0, 1500.0]]] * 2)
    env.reset(seed=0, options={"uav_position": [[0, 0, 50], [10, 10, 60]], "user_positions": users})
    np.testing.assert_array_equal(env.state.uav, [[0, 0, 50], [10, 10, 60]])
    np.testing.assert_array_equal(env.state.users, users)
    with pytest.raises(ValueError, match="uav_position"):
        env.reset(options={"uav_position": [0, 0]})
    with pytest.raises(ValueError, match="user_positions"):
        env.reset(options={"user_positions": np.zeros((4, 2))})
    with pytest.raises(ValueError, match="uav_position"):
        env.reset(options={"uav_position": [0, 0, 500]})


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"radio": "rural"}, "radio"),
        ({"h_min": 200.0}, "h_min"),
        ({"cluster_center": (1950.0, 0.0)}, "cluster_center"),
        ({"num_users": 0}, "num_users"),
        ({"user_speed": -1.0}, "user_speed"),
        ({"v_max": -5.0}, "v_max"),
        ({"raido": "urban"}, "did you mean 'radio'"),
    ],
)
def test_bad_arguments_name_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        UAVBSVectorEnv(2, **kwargs)


@pytest.mark.parametrize("radio", ["high-rise", "suburban"])
def test_los_frequency_and_rss_statistics_match_the_model(radio):
    env, users = _stats_env(radio)
    los, rss = [], []
    for _ in range(20):
        _, _, _, _, info = env.step(np.tile(HOVER, (env.num_envs, 1)))
        los.append(info["los"])
        rss.append(info["rss_dbm"])
    los, rss = np.concatenate(los), np.concatenate(rss)  # 10 000 draws per user
    n = los.shape[0]
    p = RadioParams.from_name(radio)
    h, r = np.array(60.0), np.abs(users[:, 0] - 1420.0)
    theta = np.degrees(np.arctan2(h, r))
    p_l = los_probability(theta, p.phi, p.psi)
    freq = los.mean(0)
    assert np.all(np.abs(freq - p_l) <= 4.5 * np.sqrt(p_l * (1 - p_l) / n) + 1e-9), (freq, p_l)
    base_db = (
        10 * np.log10(antenna_gain(h, r, p) / free_space_loss(np.hypot(h, r), p.carrier_frequency))
        + 30
    )
    # E[10·log10 h] is 10/ln10·(ψ(m) − ln m) for Gamma(m)/m and −10/ln10·γ for Exp(1);
    # the variances are (10/ln10)²·ψ'(m) and (10/ln10)²·π²/6.
    c = 10 / math.log(10)
    m = p.nakagami_m
    digamma_m = sum(1 / j for j in range(1, int(m))) - 0.5772156649
    trigamma_m = math.pi**2 / 6 - sum(1 / j**2 for j in range(1, int(m)))
    for k in range(len(users)):
        for is_los, mu, a, cc, fmean, fvar in (
            (True, p.mu_los, p.a_los, p.c_los, c * (digamma_m - math.log(m)), c * c * trigamma_m),
            (False, p.mu_nlos, p.a_nlos, p.c_nlos, -c * 0.5772156649, c * c * math.pi**2 / 6),
        ):
            sel = rss[los[:, k] == is_los, k]
            if sel.size < 200:
                continue
            sd = math.sqrt(shadowing_std(theta[k], a, cc) ** 2 + fvar)
            expect = base_db[k] - mu + fmean
            assert abs(sel.mean() - expect) < 4.5 * sd / math.sqrt(sel.size), (radio, k, is_los)
            assert sel.std() == pytest.approx(sd, rel=0.1)


def test_cartesian_action_map_hovers_at_zero_and_penalises_outside_the_ball():
    env = UAVBSVectorEnv(4, action_map="cartesian")
    env.reset(seed=0, options={"uav_position": [0.0, 0.0, 100.0]})
    a = np.array([[0, 0, 0], [0.5, 0, 0], [0, -1, 0], [2, 0, 0]], dtype=np.float64)
    _, _, _, _, info = env.step(a)
    np.testing.assert_allclose(
        np.stack([info["x"], info["y"], info["h"]], 1),
        [[0, 0, 100], [50, 0, 100], [0, -100, 100], [100, 0, 100]],
    )
    np.testing.assert_allclose(info["speed"], [0, 50, 100, 100])
    np.testing.assert_allclose(info["speed_violation"], [0, 0, 0, 1])
    np.testing.assert_allclose(info["angle_violation"], 0)


def test_altitude_action_map_targets_an_altitude_in_the_band_within_the_speed_limit():
    env = UAVBSVectorEnv(5, action_map="altitude")  # band [40, 150], v_max·Δt = 100 m
    env.reset(seed=0, options={"uav_position": [0.0, 0.0, 100.0]})
    a = np.array(
        [[0, 0, 1], [0, 0, -1], [0.6, 0, 1], [1, 0, 1], [2, 0, 3]], dtype=np.float64
    )  # climb to 150; descend to 40; 60 m east with 80 m of vertical room; none left; outside
    _, _, _, _, info = env.step(a)
    np.testing.assert_allclose(
        np.stack([info["x"], info["y"], info["h"]], 1),
        [[0, 0, 150], [0, 0, 40], [60, 0, 150], [100, 0, 100], [100, 0, 100]],
        atol=1e-9,
    )
    np.testing.assert_allclose(info["speed"], [50, 60, np.hypot(60, 50), 100, 100])
    np.testing.assert_allclose(info["speed_violation"], [0, 0, 0, 0, 1])
    np.testing.assert_allclose(info["angle_violation"], [0, 0, 0, 0, 2])
    assert info["boundary_violation"].max() == 0  # the band is never left
    _, _, _, _, info = env.step(np.array([[0, 0, 0]] * 5, dtype=np.float64))
    np.testing.assert_allclose(info["h"], 95.0)  # a_z = 0: the middle of the band


def test_tanh_squash_executes_tanh_of_the_raw_action_without_penalty():
    raw = np.array([[5.0, -0.3, 0.2], [-8.0, 0.0, 0.0]])
    squashed = UAVBSVectorEnv(2, squash="tanh")
    plain = UAVBSVectorEnv(2)
    assert np.isinf(squashed.single_action_space.high).all()
    for env in (squashed, plain):
        env.reset(seed=3, options={"uav_position": [0.0, 0.0, 100.0]})
    _, _, _, _, got = squashed.step(raw)
    _, _, _, _, want = plain.step(np.tanh(raw))
    for key in ("x", "y", "h", "speed", "reward"):
        np.testing.assert_array_equal(got[key], want[key])
    assert got["speed_violation"].max() == 0 and got["angle_violation"].max() == 0


@pytest.mark.parametrize("k", [2, 3])
def test_radial_squash_keeps_the_velocity_inside_its_disk_or_ball_and_inverts(k):
    from uavbs.sim.actions import radial_squash, radial_unsquash

    u = np.random.default_rng(k).normal(scale=5.0, size=(3, 2000))
    a = radial_squash(u, k)
    norm_u, norm_a = np.linalg.norm(u[:k], axis=0), np.linalg.norm(a[:k], axis=0)
    assert norm_a.max() < 1  # never outside, whatever the raw action
    np.testing.assert_allclose(norm_a, np.tanh(norm_u), rtol=1e-8)  # tanh of the length ...
    np.testing.assert_allclose(a[:k] * norm_u, u[:k] * norm_a, atol=1e-12)  # ... same direction
    np.testing.assert_array_equal(a[k:], np.tanh(u[k:]))
    small = 1e-4 * u
    np.testing.assert_allclose(radial_squash(small, k), small, rtol=1e-5)  # identity at 0
    np.testing.assert_array_equal(radial_squash(np.zeros((3, 1)), k), 0.0)
    moderate = u / 5.0  # |v| ≲ 3: tanh is still invertible in float64
    np.testing.assert_allclose(
        radial_unsquash(radial_squash(moderate, k).T, k).T, moderate, atol=1e-6
    )


def test_radial_squash_flies_any_raw_action_unpenalised_and_full_speed_is_reachable():
    from uavbs.config import TrialConfig

    env = UAVBSVectorEnv(3, action_map="altitude", squash="radial", start=(0.0, 0.0, 95.0))
    env.reset(seed=0)
    raw = np.array([[30.0, 30.0, 30.0], [-0.3, 0.4, 0.0], [0.0, 0.0, 0.0]])
    _, _, _, _, info = env.step(raw)
    assert info["speed_violation"].max() == 0 and info["angle_violation"].max() == 0
    # far out: v_max along (1, 1) horizontally; (−0.3, 0.4): tanh(0.5)·v_max; 0 hovers
    np.testing.assert_allclose(np.hypot(info["x"][:2], info["y"][:2]), [100.0, 100 * np.tanh(0.5)])
    assert info["x"][2] == info["y"][2] == 0.0
    with pytest.raises(Exception, match="squash radial is for the altitude and cartesian maps"):
        TrialConfig.model_validate({"env": {"squash": "radial"}})


@pytest.mark.parametrize("k", [2, 3])
def test_clip_squash_projects_the_velocity_into_its_disk_or_ball_and_clips_the_rest(k):
    from uavbs.sim.actions import clip_squash

    u = np.random.default_rng(k).normal(scale=2.0, size=(3, 2000))
    a = clip_squash(u, k)
    norm_u, norm_a = np.linalg.norm(u[:k], axis=0), np.linalg.norm(a[:k], axis=0)
    assert norm_a.max() < 1  # never outside, so never penalised
    inside = norm_u < 1 - 1e-9
    np.testing.assert_array_equal(a[:k, inside], u[:k, inside])  # the identity inside ...
    np.testing.assert_allclose(norm_a[~inside], 1 - 1e-9)  # ... the rim beyond it ...
    np.testing.assert_allclose(a[:k] * norm_u, u[:k] * norm_a, atol=1e-12)  # ... same direction
    np.testing.assert_array_equal(a[k:], np.clip(u[k:], -1, 1))
    np.testing.assert_array_equal(clip_squash(np.zeros((3, 1)), k), 0.0)


def test_clip_squash_flies_full_speed_from_the_unit_length_on_and_linear_below_it():
    from uavbs.config import TrialConfig

    env = UAVBSVectorEnv(4, action_map="altitude", squash="clip", start=(0.0, 0.0, 95.0))
    env.reset(seed=0)
    raw = np.array([[30.0, 30.0, 30.0], [0.6, 0.8, 0.0], [-0.3, 0.4, 0.0], [0.0, 0.0, -5.0]])
    _, _, _, _, info = env.step(raw)
    assert info["speed_violation"].max() == 0 and info["angle_violation"].max() == 0
    # v_max along (1, 1) and along (0.6, 0.8); (−0.3, 0.4): 0.5·v_max; 0 hovers and descends
    np.testing.assert_allclose(np.hypot(info["x"][:3], info["y"][:3]), [100.0, 100.0, 50.0])
    assert info["x"][3] == info["y"][3] == 0.0 and info["h"][3] < 95.0
    with pytest.raises(Exception, match="squash clip is for the altitude and cartesian maps"):
        TrialConfig.model_validate({"env": {"squash": "clip"}})


def test_distance_shaping_is_potential_based_and_leaves_the_env_reward_alone():
    kw = {"start": (0.0, 0.0, 100.0)}
    shaped, plain = UAVBSVectorEnv(2, shaping_weight=2.0, **kw), UAVBSVectorEnv(2, **kw)
    for env in (shaped, plain):
        env.reset(seed=1)
    a = np.array([[1.0, -0.75, 0.0], [-1.0, 0.0, 0.0]])  # full speed north-east; hover
    _, r_s, _, _, info_s = shaped.step(a)
    _, r_p, _, _, info_p = plain.step(a)
    np.testing.assert_array_equal(info_s["reward"], r_p)  # the env's r1 is untouched
    d0 = math.hypot(1500, 1500)
    want = 2.0 / 100.0 * (d0 - 0.99 * info_s["distance"])  # γΦ(s′) − Φ(s), Φ = −w·d/(v_max·Δt)
    np.testing.assert_allclose(r_s - r_p, want)
    assert want[0] > want[1]  # flying at the cluster is worth more than hovering
    np.testing.assert_array_equal(info_p["shaping"], 0.0)
    with pytest.raises(Exception, match="shaping_gamma"):
        from uavbs.config import TrialConfig

        TrialConfig.model_validate({"env": {"shaping_weight": 1.0}, "trpo": {"gamma": 0.95}})


@functools.cache
def _default_map_summaries() -> dict[str, dict]:
    """Each reference policy's summary under the default (paper's) action map, computed once."""
    from uavbs.sim.policies import REFERENCES
    from uavbs.system.evaluation import evaluate_reference, summarise

    return {
        name: summarise(evaluate_reference(name, EnvConfig(), 4, 3).to_pandas())
        for name in REFERENCES
    }


@pytest.mark.slow
@pytest.mark.parametrize(
    ("action_map", "squash"),
    [(m, s) for m in ("affine", "cartesian", "altitude") for s in ("none", "tanh")]
    + [(m, s) for m in ("cartesian", "altitude") for s in ("radial", "clip")],
)
def test_reference_policies_fly_the_same_in_every_action_parameterisation(action_map, squash):
    from uavbs.sim.policies import REFERENCES
    from uavbs.system.evaluation import evaluate_reference, summarise

    base = _default_map_summaries()
    cfg = EnvConfig(action_map=action_map, squash=squash)
    for name in REFERENCES:
        got = summarise(evaluate_reference(name, cfg, 4, 3).to_pandas())
        # the calibrated filter flies to its posterior's argmax cell, which its measured (noisier)
        # profile lets round-off of the maps flip between two near-equal cells: the same flight
        # within a cell and a few slots (the model-based filter keeps the tight bound)
        far, dr = (150.0, 0.03) if name == "Bayes filter (RSS only, calibrated)" else (1.0, 1e-3)
        assert got["final_distance"] == pytest.approx(base[name]["final_distance"], abs=far), name
        assert got["delta_r"] == pytest.approx(base[name]["delta_r"], abs=dr), name


def test_the_rss_rule_reads_the_newest_rss_whatever_else_the_observation_holds():
    from uavbs.system.evaluation import evaluate_reference, summarise

    name = "run-and-tumble (RSS only)"
    base = summarise(evaluate_reference(name, EnvConfig(), 4, 3).to_pandas())
    for extra in ({"history": 4}, {"observe_position": True}, {"critic_position": True}):
        got = summarise(evaluate_reference(name, EnvConfig(**extra), 4, 3).to_pandas())
        assert got["final_distance"] == pytest.approx(base["final_distance"]), extra


def test_a_critic_that_sees_the_cluster_centre_gets_it_last_and_the_policy_does_not():
    from uavbs.sim.env import policy_observation_size

    env = UAVBSVectorEnv(3, cluster_center="random", critic_position=True, critic_center=True)
    obs, _ = env.reset(seed=2)
    assert obs.shape == (3, 10 + 3 + 2) and policy_observation_size(env.cfg) == 10
    np.testing.assert_allclose(obs[:, -2:], env.state.center / 2000.0, rtol=1e-6)


def test_odometry_is_the_displacement_since_the_start_the_altitude_and_the_wall_event():
    env = UAVBSVectorEnv(2, observe_odometry=True, action_map="cartesian", critic_position=True)
    assert env.policy_observation_size == 10 + 5 and env.single_observation_space.shape == (18,)
    start = np.array([[1950.0, -300.0, 95.0], [0.0, 0.0, 40.0]])
    obs, _ = env.reset(seed=0, options={"uav_position": start})
    np.testing.assert_allclose(obs[:, 10:15], [[0, 0, 0, 0, 0], [0, 0, -1, 0, 0]], atol=1e-6)
    # +x at full speed: env 0 is stopped by the wall at x = 2000 (50 m in), env 1 flies 100 m
    obs, *_ = env.step(np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(obs[:, 10:15], [[0.025, 0, 0, 1, 0], [0.05, 0, -1, 0, 0]], atol=1e-6)
    obs, *_ = env.step(np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))  # off the wall; −y
    np.testing.assert_allclose(
        obs[:, 10:15], [[-0.025, 0, 0, 0, 0], [0.05, -0.05, -1, 0, 0]], atol=1e-6
    )
    # the same flight from elsewhere (off the walls) measures the same odometry
    env.reset(seed=0, options={"uav_position": start - [[1000, 0, 0], [-500, 0, 0]]})
    for action in ([[1.0, 0.0, 0.0]] * 2, [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]):
        moved, *_ = env.step(np.array(action))
    np.testing.assert_allclose(
        moved[:, 10:15], [[0, 0, 0, 0, 0], [0.05, -0.05, -1, 0, 0]], atol=1e-6
    )


@pytest.mark.parametrize("k", [2, 3])
def test_a_residual_is_added_then_projected_into_the_maps_disk_or_ball(k):
    from uavbs.sim.actions import add_residual

    rng = np.random.default_rng(k)
    offset, residual = rng.uniform(-1, 1, (3, 500)), rng.uniform(-1, 1, (3, 500))
    got = add_residual(offset.copy(), residual, k)
    for j in range(500):  # one column at a time, as written in the docstring
        c = offset[:, j] + residual[:, j]
        want = np.concatenate([c[:k] / max(np.linalg.norm(c[:k]), 1.0), np.clip(c[k:], -1, 1)])
        np.testing.assert_allclose(got[:, j], want, rtol=1e-12, atol=1e-15)
    assert (np.linalg.norm(got[:k], axis=0) <= 1 + 1e-12).all()
    np.testing.assert_array_equal(
        add_residual(offset.copy(), -offset, k), 0.0
    )  # −offset commands 0


@pytest.mark.parametrize(
    ("action_map", "squash"), [("altitude", "radial"), ("cartesian", "tanh"), ("altitude", "clip")]
)
def test_a_zero_residual_on_the_belief_mode_flies_the_filter_policy(action_map, squash):
    from uavbs.sim.policies import BeliefPolicy
    from uavbs.system.evaluation import evaluate_reference, summarise
    from uavbs.system.sampler import run_episodes

    common = dict(action_map=action_map, squash=squash, observe_belief=True)
    filter_cfg = EnvConfig(**common)
    residual_env = UAVBSVectorEnv(4, config=EnvConfig(**common, action_offset="belief-mode"))
    zero = run_episodes(residual_env, 3, lambda obs: np.zeros((len(obs), 3))).to_pandas()
    ref = evaluate_reference(BeliefPolicy.name, filter_cfg, 4, 3).to_pandas()
    got, want = summarise(zero), summarise(ref)
    assert got["final_distance"] == pytest.approx(want["final_distance"], abs=1.0)
    assert got["delta_r"] == pytest.approx(want["delta_r"], abs=1e-3)
    np.testing.assert_allclose(zero.x.to_numpy(), ref.x.to_numpy(), atol=1.0)
    # and the references under a residual config still fly their own absolute actions
    offset_ref = evaluate_reference(BeliefPolicy.name, residual_env.cfg, 4, 3).to_pandas()
    np.testing.assert_array_equal(offset_ref.x.to_numpy(), ref.x.to_numpy())


def test_a_residual_that_cancels_the_filter_action_hovers():
    cfg = EnvConfig(
        action_map="cartesian", squash="tanh", observe_belief=True, action_offset="belief-mode"
    )
    env = UAVBSVectorEnv(3, config=cfg)
    env.reset(seed=5)
    before = env.state.uav.copy()
    cancel = np.arctanh(np.clip(-env._filter_action().T, -1 + 1e-12, 1 - 1e-12))
    env.step(cancel)
    np.testing.assert_allclose(env.state.uav, before, atol=1e-4)


@pytest.mark.parametrize(
    ("env", "match"),
    [
        ({"action_offset": "belief-mode"}, "reads the belief filter"),
        (
            {"action_offset": "belief-mode", "observe_belief": True, "squash": "tanh"},
            "not action_map affine with squash tanh",
        ),
        (
            {"action_offset": "belief-mode", "observe_belief": True, "action_map": "altitude"},
            "not action_map altitude with squash none",
        ),
    ],
)
def test_an_action_offset_without_its_belief_map_or_squash_is_refused(env, match):
    with pytest.raises(ValueError, match=match):
        EnvConfig(**env)
