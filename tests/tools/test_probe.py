"""`uavbs probe`: a linear probe of a recurrent policy's state, and its two references."""

import numpy as np
import pandas as pd
import pytest

from uavbs.config import ConfigError, TrialConfig
from uavbs.learn.trpo import TRPOLearner
from uavbs.sim.env import UAVBSVectorEnv, observation_size
from uavbs.system.checkpoint import save_checkpoint
from uavbs.tools.cli import main
from uavbs.tools.probe import (
    fit_probe,
    mean_label_mse,
    probe,
    probe_all,
    probe_mse,
    range_only_mse,
    rollout_features,
)


def test_the_probe_is_the_least_squares_fit_with_a_bias():
    g = np.random.default_rng(0)
    h, w_true = g.normal(size=(200, 5)), g.normal(size=(6, 3))
    y = np.c_[h, np.ones(200)] @ w_true + 0.1 * g.normal(size=(200, 3))
    want, *_ = np.linalg.lstsq(np.c_[h, np.ones(200)], y, rcond=None)
    np.testing.assert_allclose(fit_probe(h, y, ridge=0.0), want, rtol=1e-9, atol=1e-12)
    brute = np.mean([np.sum((np.r_[h[n], 1.0] @ want - y[n]) ** 2) for n in range(200)])
    assert probe_mse(want, h, y) == pytest.approx(brute, rel=1e-9)


def _labels(offset: np.ndarray) -> np.ndarray:
    return np.c_[offset, np.hypot(offset[:, 0], offset[:, 1])]


def test_the_references_know_nothing_and_the_range_alone():
    g = np.random.default_rng(1)
    r, bearing = g.uniform(0.1, 1.0, 40_000), g.uniform(0, 2 * np.pi, 40_000)
    uniform = _labels(np.c_[r * np.cos(bearing), r * np.sin(bearing)])
    fit, test = uniform[:20_000], uniform[20_000:]
    brute = np.mean(np.sum((test - fit.mean(0)) ** 2, axis=1))
    assert mean_label_mse(fit, test) == pytest.approx(brute, rel=1e-9)
    # the bearing uniform whatever the range: the range tells nothing of the offset, E‖d‖² = E r²
    assert range_only_mse(fit, test) == pytest.approx(np.mean(test[:, 2] ** 2), rel=0.02)
    # the bearing a function of the range: knowing the range is knowing the offset
    tied = _labels(np.c_[r * np.cos(3 * r), r * np.sin(3 * r)])
    assert range_only_mse(tied[:20_000], tied[20_000:], bins=200) < 1e-3


def _recurrent_checkpoint(tmp_path, **env):
    cfg = TrialConfig.model_validate(
        {
            "env": {"max_steps": 25, "observe_odometry": True, **env},
            "trpo": {
                "policy": "gru",
                "fvp": "double_backprop",
                "recurrent_size": 16,
                "hidden_sizes": [16],
                "batch_size": 50,
            },
            "rollout": {"num_envs_per_worker": 2},
        }
    )
    obs_dim = observation_size(UAVBSVectorEnv(1, config=cfg.env).cfg)
    learner = TRPOLearner(obs_dim, 3, cfg.trpo, seed=0)
    d = tmp_path / "exp" / "tune" / "t000_seed=0" / "checkpoint_000000"
    state = {"iteration": 1, "env_steps": 0, "learner": learner.state_dict(), "workers": []}
    save_checkpoint(d, 1, state | {"config": cfg.model_dump_json()})
    return cfg, d / "checkpoint_000001.pt"


def test_each_row_is_the_state_after_a_slot_beside_the_offset_the_policy_read(tmp_path):
    cfg, path = _recurrent_checkpoint(tmp_path, cluster_center="random")
    h, y, episode = rollout_features(path, 6, seed=3)
    assert h.shape == (6 * 25, 16) and np.bincount(episode).tolist() == [25] * 6
    np.testing.assert_allclose(y[:, 2], np.hypot(y[:, 0], y[:, 1]), rtol=1e-12)
    env = UAVBSVectorEnv(6, config=cfg.env)
    env.reset(seed=3)
    start = (env.state.center - env.state.uav[:, :2]) / cfg.env.area_half_width
    assert episode[:6].tolist() == list(range(6))  # slot by slot: the first rows are slot 0
    np.testing.assert_allclose(y[:6, :2], start, rtol=1e-6)


def test_a_state_that_reads_the_position_holds_the_offset_of_a_fixed_cluster(tmp_path):
    # the policy sees its position, the cluster stays put: the offset is linear in what it read
    _, seen = _recurrent_checkpoint(tmp_path / "a", observe_position=True, start="random")
    _, blind = _recurrent_checkpoint(tmp_path / "b", start="random")
    knows, guesses = probe(seen, 40, seed=0), probe(blind, 40, seed=0)
    assert knows["r2"] > 0.5 and guesses["r2"] < 0.3, (knows, guesses)  # 0.71 and 0.07
    assert knows["mse_probe"] < 0.5 * guesses["mse_probe"]


def test_the_command_writes_one_row_per_trial(tmp_path, capsys):
    _recurrent_checkpoint(tmp_path)
    out = tmp_path / "probe.csv"
    assert main(["probe", str(tmp_path / "exp"), "--episodes", "4", "--out", str(out)]) == 0
    table = pd.read_csv(out)
    assert table.trial_id.tolist() == ["t000_seed=0"] and table.mse_probe.notna().all()
    assert "mse_range_only" in capsys.readouterr().out


def test_two_experiments_of_one_name_keep_apart_rows(tmp_path):
    _recurrent_checkpoint(tmp_path / "runs")
    _recurrent_checkpoint(tmp_path / "carried")
    table = probe_all([str(tmp_path / d / "exp") for d in ("runs", "carried")], None, 4, 0, None)
    assert table.experiment.tolist() == ["runs/exp", "carried/exp"]


def test_a_policy_without_a_memory_is_refused_by_name(tmp_path, capsys):
    cfg = TrialConfig.model_validate({"env": {"max_steps": 10}, "trpo": {"hidden_sizes": [8]}})
    learner = TRPOLearner(observation_size(cfg.env), 3, cfg.trpo, seed=0)
    d = tmp_path / "exp" / "tune" / "t000_seed=0" / "checkpoint_000000"
    state = {"iteration": 1, "env_steps": 0, "learner": learner.state_dict(), "workers": []}
    save_checkpoint(d, 1, state | {"config": cfg.model_dump_json()})
    with pytest.raises(ConfigError, match=r"trpo\.policy: mlp has no memory"):
        probe_all([str(tmp_path / "exp")], None, 4, 0, None)
    assert main(["probe", str(tmp_path / "exp")]) == 2
    assert "checkpoint_000001.pt: trpo.policy: mlp" in capsys.readouterr().err
