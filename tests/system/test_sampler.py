"""The sampler (acting only): record-batch layout, episode bookkeeping, state round trip."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from uavbs.config import EnvConfig, TRPOConfig
from uavbs.sim.env import UAVBSEnv
from uavbs.system import schema
from uavbs.system.sampler import Sampler, mean_actions, telemetry_values

TRPO = TRPOConfig(hidden_sizes=(8,))


def _sampler(num_envs=3, max_steps=5, offset=2):
    return Sampler(
        "uavbs/UAVBS-v0", EnvConfig(max_steps=max_steps), TRPO, num_envs, seed=1, env_offset=offset
    )


def _col(rb, name):
    return rb.column(name).to_numpy(zero_copy_only=False)


def test_rows_are_time_major_and_the_batch_edge_is_cut():
    s = _sampler()
    rb = s.sample(4)
    assert rb.schema.equals(schema.trajectory_schema(s.obs_dim, s.act_dim))
    assert rb.num_rows == 12
    np.testing.assert_array_equal(_col(rb, schema.ENV_INDEX), np.tile([2, 3, 4], 4))
    np.testing.assert_array_equal(_col(rb, schema.STEP), np.repeat(np.arange(4), 3))
    np.testing.assert_array_equal(_col(rb, schema.CUT), np.repeat([False, False, False, True], 3))
    np.testing.assert_array_equal(_col(rb, schema.VERSION), -1)
    assert s.env_steps == 12


def test_episodes_carry_on_across_calls_and_restart_at_the_time_limit():
    s = _sampler(num_envs=2, max_steps=5)
    first, second = s.sample(3), s.sample(3)
    steps = np.concatenate([_col(first, schema.STEP), _col(second, schema.STEP)]).reshape(6, 2)
    np.testing.assert_array_equal(steps[:, 0], [0, 1, 2, 3, 4, 0])
    trunc = np.concatenate([_col(first, schema.TRUNCATED), _col(second, schema.TRUNCATED)]).reshape(
        6, 2
    )
    np.testing.assert_array_equal(trunc[:, 0], [False, False, False, False, True, False])
    ids = np.concatenate([_col(first, schema.EPISODE_ID), _col(second, schema.EPISODE_ID)]).reshape(
        6, 2
    )
    assert len(set(ids[:5, 0])) == 1 and ids[5, 0] != ids[4, 0] and ids[5, 0] not in ids[:, 1]
    rets = _col(second, schema.EPISODE_RETURN).reshape(3, 2)
    rewards = np.concatenate([_col(first, schema.REWARD), _col(second, schema.REWARD)]).reshape(
        6, 2
    )
    assert rets[1, 0] == pytest.approx(rewards[:5, 0].sum(), rel=1e-5)
    assert np.isnan(rets[[0, 2], 0]).all()


def test_next_obs_is_the_final_observation_where_truncated_and_the_next_row_otherwise():
    s = _sampler(num_envs=2, max_steps=3)
    rb = s.sample(4)
    obs = np.stack(_col(rb, schema.OBS)).reshape(4, 2, -1)
    nxt = np.stack(_col(rb, schema.NEXT_OBS)).reshape(4, 2, -1)
    np.testing.assert_array_equal(nxt[:2], obs[1:3])  # within the episode
    assert not np.array_equal(nxt[2], obs[3])  # step 3 is the time limit: obs[3] is a fresh reset


def test_state_dict_round_trip_continues_exactly():
    a = _sampler()
    a.sample(3)
    sd = a.state_dict()
    b = _sampler()
    b.load_state_dict(sd)
    b.generator.set_state(a.generator.get_state())
    b.policy.load_state_dict(a.policy.state_dict())
    ra, rb = a.sample(4), b.sample(4)
    for name in (schema.OBS, schema.ACTION, schema.REWARD, schema.EPISODE_ID, schema.STEP):
        np.testing.assert_array_equal(np.stack(_col(ra, name)), np.stack(_col(rb, name)))


class _Wrapped(gym.Wrapper):
    """A user's own wrapper of the uavbs env (its step info passes through)."""

    def __init__(self, **kwargs):
        super().__init__(UAVBSEnv(**kwargs))


def test_telemetry_values_are_nan_where_missing_or_masked():
    info = {"h": np.array([50.0, 0.0, 70.0]), "_h": np.array([True, False, True])}
    np.testing.assert_array_equal(telemetry_values(info, "h"), [50.0, np.nan, 70.0])
    assert np.isnan(telemetry_values(info, "x", 3)).all()


def test_a_wrapped_env_through_gymnasium_sync_reports_the_same_telemetry_as_the_native_env():
    if "test/WrappedUAVBS-v0" not in gym.registry:
        gym.register("test/WrappedUAVBS-v0", entry_point=_Wrapped, kwargs={"max_steps": 3})
    # every env reaches the time limit in the same step: Gymnasium resets it inside that step and
    # the step's own info moves to `final_info`
    samplers = []
    for env_id in ("test/WrappedUAVBS-v0", "uavbs/UAVBS-v0"):
        torch.manual_seed(0)  # the same initial policy
        samplers.append(Sampler(env_id, EnvConfig(max_steps=3), TRPO, 4, seed=0))
    wrapped, native = (s.sample(8) for s in samplers)
    for name in schema.TELEMETRY:
        np.testing.assert_array_equal(_col(wrapped, name), _col(native, name), err_msg=name)
    assert schema.batch_means([wrapped]) == schema.batch_means([native])


def test_a_restarted_worker_draws_new_streams_not_a_replay():
    from uavbs.config import TrialConfig
    from uavbs.system.sampler import worker_seed

    cfg = TrialConfig.model_validate(
        {"rollout": {"num_envs_per_worker": 4}, "trpo": {"batch_size": 2000, "hidden_sizes": [8]}}
    )
    assert worker_seed(0, 0, 0) == int(
        np.random.SeedSequence([0, 0]).generate_state(1)[0]
    )  # as before
    seeds = {worker_seed(0, 0, r) for r in range(4)} | {worker_seed(0, 1, r) for r in range(4)}
    assert len(seeds) == 8
    first, again, restarted = (Sampler.for_worker(cfg, 0, r) for r in (0, 0, 1))
    np.testing.assert_array_equal(first.obs, again.obs)  # deterministic
    assert not np.allclose(first.obs, restarted.obs)  # the users and the UAV start elsewhere
    a, b = first.sample(5), restarted.sample(5)
    assert not np.allclose(np.stack(_col(a, schema.REWARD)), np.stack(_col(b, schema.REWARD)))


def test_the_default_layout_is_whole_episodes_and_others_cover_every_phase():
    from uavbs.config import TrialConfig
    from uavbs.system.sampler import episode_phases

    default = TrialConfig()  # N = 10 000 = 20 envs × 500 steps, T = 500
    assert default.rollout.num_envs_per_worker * default.rollout.num_workers == 20
    assert episode_phases(default) is None

    def run(envs, steps, iterations, max_steps=50):
        cfg = TrialConfig.model_validate(
            {
                "env": {"max_steps": max_steps},
                "rollout": {"num_envs_per_worker": envs},
                "trpo": {"batch_size": envs * steps, "hidden_sizes": [8]},
            }
        )
        s = Sampler.for_worker(cfg, 0)
        return [s.sample(steps) for _ in range(iterations)]

    # whole episodes (the default's shape, smaller): every batch ends one episode per env
    for rb in run(envs=4, steps=50, iterations=3):
        assert _col(rb, schema.TRUNCATED).sum() == 4
        assert set(_col(rb, schema.STEP)) == set(range(50))
        assert np.isfinite(_col(rb, schema.EPISODE_RETURN)).sum() == 4
    # 10 envs × 10 steps of a 50-step episode (the old default's 100 × 100 of 500): staggered,
    # so every batch holds every phase, and no metric cycles with the batch's phase
    batches = run(envs=10, steps=10, iterations=10)
    for rb in batches:
        assert set(_col(rb, schema.STEP)) == set(range(50))
    h = [schema.batch_means([rb])["h"] for rb in batches]
    assert np.isfinite(h).all()
    returns = np.concatenate([_col(rb, schema.EPISODE_RETURN) for rb in batches])
    # in 100 steps env 0 (phase 0) ends two whole episodes, env g > 0 (phase 5g) its part-way first
    # one, which reports no return, and one whole one
    assert np.isfinite(returns).sum() == 2 + 9
    with pytest.raises(ValueError, match="every phase"):
        run(envs=10, steps=2, iterations=1)  # N = 20 < T = 50: cannot cover an episode


def test_a_privileged_critic_sees_the_position_and_the_policy_does_not():
    from uavbs.config import TrialConfig
    from uavbs.system.local_trial import LocalTrainer

    cfg = TrialConfig.model_validate(
        {
            "env": {"max_steps": 20, "critic_position": True},
            "rollout": {"num_envs_per_worker": 4},
            "trpo": {"batch_size": 80, "hidden_sizes": [8], "value_minibatch": 40},
        }
    )
    trainer = LocalTrainer(cfg)
    s, learner = trainer.samplers[0], trainer.learner
    assert (s.obs_dim, s.policy_dim) == (13, 10)
    assert learner.policy.trunk[0].in_features == 10 and learner.value.trunk[0].in_features == 13
    obs = s.obs.copy()
    moved = obs.copy()
    moved[:, -3:] += 0.5  # another position: the policy's action does not change
    act = mean_actions(s.policy, len(obs))
    np.testing.assert_array_equal(act(obs), act(moved))
    row = trainer.iterate()
    assert row["iteration"] == 1 and np.isfinite(row["trpo_value_loss_after"])
    with pytest.raises(ValueError, match="already sees the position"):
        EnvConfig(critic_position=True, observe_position=True)
