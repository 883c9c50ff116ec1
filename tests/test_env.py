"""The batched UAV-BS env: API, dynamics, telemetry, seeding and the statistics it produces."""

import io
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import uavbs  # noqa: F401  (registers the env)
from uavbs.config import ConfigError
from uavbs.sim.env import TELEMETRY_PER_USER, TELEMETRY_SCALARS, UAVBSEnv, UAVBSVectorEnv
from uavbs.sim.radio import RadioParams, antenna_gain, free_space_loss, los_probability, shadowing_std

HOVER = np.array([-1.0, 0.0, 0.0])  # speed v_min = 0


def test_registered_with_both_entry_points_and_kwargs():
    env = gym.make("uavbs/UAVBS-v0", radio="suburban", reward="r2", num_users=4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4,)
    vec = gym.make_vec("uavbs/UAVBS-v0", num_envs=3, vectorization_mode="vector_entry_point",
                       history=2, observe_position=True)  # fmt: skip
    assert isinstance(vec.unwrapped, UAVBSVectorEnv)
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (3, 2 * 10 + 3 + 3)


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
    np.testing.assert_allclose(info["sum_rate"], info["rate"].sum(1, dtype=np.float64), rtol=1e-6)  # f32 sums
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


def test_vector_env_equals_single_envs_with_same_seeds():
    b, steps = 4, 520  # crosses one truncation (T = 500) and the autoreset
    vec = UAVBSVectorEnv(b)
    singles = [UAVBSEnv() for _ in range(b)]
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
        assert np.all(np.hypot(env.state.users[..., 0] - 1500, env.state.users[..., 1] - 1500) <= 100 + 1e-9)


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
    users = np.array([[1500 + 60 * math.cos(a), 1500 + 60 * math.sin(a)] for a in np.linspace(0, 6, 10)])
    h = 60 * math.tan(math.pi / 3)  # max_k r_k · tan(π/2 − w/2) = 103.9 m, inside the band
    env = UAVBSVectorEnv(8, user_speed=0.0)
    env.reset(seed=0, options={"uav_position": [1500.0, 1500.0, h], "user_positions": users})
    for _ in range(20):
        _, _, _, _, info = env.step(np.tile(HOVER, (8, 1)))
        np.testing.assert_array_equal(info["delta_r"], 1.0)
        np.testing.assert_allclose(info["h"], h)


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


def _stats_env(radio, n_envs=500):
    users = np.array([[1500.0 + 40.0 * i, 1500.0] for i in range(-2, 3)])  # r = 0, 40, 80 m from (1500,1500)
    env = UAVBSVectorEnv(n_envs, radio=radio, num_users=5, user_speed=0.0)
    env.reset(seed=11, options={"uav_position": [1420.0, 1500.0, 60.0], "user_positions": users})
    return env, users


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
    base_db = 10 * np.log10(antenna_gain(h, r, p) / free_space_loss(np.hypot(h, r), p.carrier_frequency)) + 30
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


def test_stream_draws_have_their_distributions():
    # Box–Muller normals, the user step (heading uniform, length U[0, u_max·Δt]) and the
    # LoS threshold, straight from the per-env streams of a 64-env batch.
    from uavbs.sim.streams import EnvStreams

    p = RadioParams.from_name("urban")
    s = EnvStreams(64, 10, p, user_step=1.5)

    def copied(d: object) -> object:  # the draws are views into a block that the next refill overwrites
        return type(d)(*(copied(x) if isinstance(x, tuple) else x.copy() for x in d))

    steps = [copied(s.step_draws()) for _ in range(300)]
    z = np.concatenate([d.channel.z_shadow.ravel() for d in steps]).astype(np.float64)
    n = z.size  # 192 000
    assert abs(z.mean()) < 4 / math.sqrt(n) and z.var() == pytest.approx(1.0, rel=0.02)
    assert np.mean(z**4) == pytest.approx(3.0, rel=0.05) and abs(np.mean(z**3)) < 0.05
    dx = np.concatenate([d.user_dx.ravel() for d in steps])
    dy = np.concatenate([d.user_dy.ravel() for d in steps])
    length = np.hypot(dx, dy)
    assert length.max() <= 1.5 + 1e-6 and length.mean() == pytest.approx(0.75, rel=0.01)
    assert abs(np.mean(np.arctan2(dy, dx) > 0) - 0.5) < 0.01
    thr = np.concatenate([d.channel.los_elevation.ravel() for d in steps])
    theta = math.radians(45.0)
    want = 1 / (1 + p.phi * math.exp(-p.psi * (45.0 - p.phi)))
    assert np.mean(theta > thr) == pytest.approx(want, abs=4 * math.sqrt(want * (1 - want) / n))


def test_stream_values_depend_only_on_the_seed_and_the_steps_since_seeding():
    # An env reseeded mid-block (spliced in out of phase with the block) and the envs around
    # it see exactly what single streams seeded the same way see, across several refills; a
    # reseed of every env mid-block restarts the block.
    from uavbs.sim.streams import EnvStreams

    p = RadioParams.from_name("high-rise")

    def rows(d: object, i: int) -> np.ndarray:
        return np.concatenate([d.user_dx[i], d.user_dy[i], *(x[i] for x in d.channel)])

    def single(seed: int, steps: int, skip: int = 0) -> np.ndarray:
        s = EnvStreams(1, 4, p, user_step=1.5, block=5)
        for _ in range(skip):  # a single env stepped a while, then reseeded mid-block
            s.step_draws()
        s.seed([0], [seed])
        return np.stack([rows(s.step_draws(), 0) for _ in range(steps)])

    s = EnvStreams(3, 4, p, user_step=1.5, block=5)
    s.seed(range(3), [10, 11, 12])
    got: list[list[np.ndarray]] = [[], [], []]
    for t in range(23):
        if t == 8:
            s.seed([1], [99])
        d = s.step_draws()
        for i in range(3):
            got[i].append(rows(d, i))
    np.testing.assert_array_equal(np.stack(got[0]), single(10, 23))
    np.testing.assert_array_equal(np.stack(got[2]), single(12, 23))
    np.testing.assert_array_equal(np.stack(got[1][8:]), single(99, 15))
    np.testing.assert_array_equal(np.stack(got[1][:8]), single(11, 8))
    np.testing.assert_array_equal(single(99, 15, skip=3), single(99, 15))
    # and the splice survives a checkpoint
    s2 = EnvStreams(3, 4, p, user_step=1.5, block=5)
    s2.load_state_dict(s.state_dict())
    for _ in range(12):
        np.testing.assert_array_equal(np.stack(rows(s2.step_draws(), 1)), np.stack(rows(s.step_draws(), 1)))


def test_state_dict_resumes_exactly_and_refuses_another_stream_format():
    import torch

    env = UAVBSVectorEnv(3)
    env.reset(seed=2)
    for _ in range(40):  # mid-block: the cached uniforms and the cursor matter
        env.step(np.full((3, 3), 0.2))
    saved = env.state_dict()
    buf = io.BytesIO()
    torch.save(saved, buf)
    buf.seek(0)
    loaded = torch.load(buf, weights_only=True)  # checkpoints are read this way
    want = [env.step(np.full((3, 3), -0.3))[1] for _ in range(60)]  # crosses a block refill
    other = UAVBSVectorEnv(3)
    other.reset(seed=99)
    other.load_state_dict(loaded)
    got = [other.step(np.full((3, 3), -0.3))[1] for _ in range(60)]
    np.testing.assert_array_equal(np.stack(got), np.stack(want))
    old = dict(loaded, streams={k: v for k, v in loaded["streams"].items() if k != "format"})
    with pytest.raises(ValueError, match="env streams: saved as 'pcg64-1'"):
        UAVBSVectorEnv(3).load_state_dict(old)
