"""`uavbs evaluate`: a checkpoint's policy and the references on the same draws."""

import math
import warnings

import numpy as np
import pandas as pd
import pytest

from uavbs.config import ConfigError, TrialConfig
from uavbs.learn.nets import make_policy
from uavbs.learn.trpo import TRPOLearner
from uavbs.sim.env import UAVBSVectorEnv
from uavbs.sim.policies import REFERENCES
from uavbs.system.checkpoint import CheckpointError, save_checkpoint
from uavbs.system.sampler import env_dims
from uavbs.tools.evaluate import (
    evaluate,
    evaluate_checkpoint,
    find_checkpoints,
    posterior_steering,
    result_labels,
)

CFG = TrialConfig.model_validate(
    {"env": {"max_steps": 40}, "trpo": {"hidden_sizes": [16], "batch_size": 800}}
)


def _experiment(root, iterations=(2, 4), name="exp", cfg=CFG, trial="t000_seed=0", obs_dim=10):
    learner = TRPOLearner(obs_dim, 3, cfg.trpo, seed=0)
    for k, it in enumerate(iterations):
        d = root / name / "tune" / trial / f"checkpoint_{k:06d}"
        state = {
            "iteration": it,
            "env_steps": 0,
            "learner": learner.state_dict(),
            "workers": [],
            "config": cfg.model_dump_json(),
        }
        save_checkpoint(d, it, state)
    return root / name


@pytest.mark.slow
def test_evaluate_writes_the_policy_and_the_references_on_the_same_draws(tmp_path):
    exp = _experiment(tmp_path)
    assert find_checkpoints(str(exp), None, None)["t000_seed=0"].name == "checkpoint_000004.pt"
    summary = evaluate(str(exp), str(tmp_path / "out"), episodes=3, seed=7, start="0,0,100")
    assert list(summary.policy) == [
        "trained (t000_seed=0)",
        "hover",
        "fly-to-cluster",
        "run-and-tumble (RSS only)",
        "Bayes filter (RSS only, model-based)",
        "Bayes filter (RSS only, calibrated)",
    ]
    traj = pd.read_parquet(tmp_path / "out" / "trajectories.parquet")
    assert set(traj.groupby("policy").episode.nunique()) == {3}
    first = traj[traj.step == 0]
    hover = first[first.policy == "hover"]
    np.testing.assert_allclose(hover[["x", "y", "h"]].to_numpy(), [[0, 0, 100]] * 3)  # --start
    # common random numbers: the heuristic's rate (users and draws only) is the same under every policy
    heur = traj.pivot_table(
        index=["episode", "step"], columns="policy", values="heuristic_sum_rate"
    )
    assert np.allclose(heur.to_numpy(), heur.to_numpy()[:, :1])
    fly = summary.set_index("policy").loc["fly-to-cluster"]
    assert fly.near_at_end == 1.0 and fly.delta_r > 0.5
    assert (tmp_path / "out" / "summary.csv").is_file()
    assert (tmp_path / "out" / "trajectories.png").stat().st_size > 10_000


def test_evaluate_refuses_bad_input_with_the_field(tmp_path):
    exp = _experiment(tmp_path)
    with pytest.raises(ConfigError, match="--start"):
        evaluate(str(exp), str(tmp_path / "o"), start="1,2")
    with pytest.raises(ConfigError, match="start"):
        evaluate(str(exp), str(tmp_path / "o"), start="9999,0,100")  # outside the area
    with pytest.raises(CheckpointError, match="iteration 3"):
        evaluate(str(exp), str(tmp_path / "o"), iteration=3)
    with pytest.raises(FileNotFoundError, match="no tune/"):
        evaluate(str(tmp_path / "nowhere"), str(tmp_path / "o"))
    with pytest.raises(ConfigError, match="--episodes"):
        evaluate(str(exp), str(tmp_path / "o"), episodes=0)
    (tmp_path / "file").write_text("kept")
    with pytest.raises(ConfigError, match="a file, not a folder"):
        evaluate(str(exp), str(tmp_path / "file"))
    assert (tmp_path / "file").read_text() == "kept"
    for bad, field in [
        ("env.nope=1", "env.nope"),
        ("trpo.gamma=0.5", "trpo.gamma"),
        ("env.belief_profile=guess", "belief_profile"),
    ]:
        with pytest.raises(ConfigError, match=field):
            evaluate(str(exp), str(tmp_path / "o"), overrides=[bad])
    assert not (tmp_path / "o").exists()  # refused before any work


@pytest.mark.slow
def test_evaluate_set_changes_the_trained_trials_env(tmp_path):
    exp = _experiment(tmp_path)
    summary = evaluate(str(exp), str(tmp_path / "o"), episodes=2, overrides=["env.radio=suburban"])
    assert set(summary.radio) == {"suburban"}  # the trial's episodes and the references' world


def test_results_of_the_same_folder_name_are_told_apart_by_their_parents(tmp_path):
    assert result_labels(["runs/a", "runs/b"]) == ["a", "b"]
    assert result_labels(["runs/exp", "runs/carried/x/exp", "old/y/exp/"]) == [
        "runs/exp",
        "x/exp",
        "y/exp",
    ]
    assert result_labels([str(tmp_path / "exp")]) == ["exp"]
    with pytest.raises(ConfigError, match=r"runs/a/: the same results given twice"):
        result_labels(["runs/a", "runs/b", "runs/a/"])


@pytest.mark.slow
def test_evaluate_takes_several_experiments_and_runs_the_references_once_per_world(tmp_path):
    suburban = CFG.model_copy(update={"env": CFG.env.model_copy(update={"radio": "suburban"})})
    cartesian = CFG.model_copy(
        update={"env": CFG.env.model_copy(update={"action_map": "cartesian", "squash": "tanh"})}
    )
    paths = [
        str(_experiment(tmp_path, (2,), "a", CFG, "t000_seed=0_reward=r1")),
        str(_experiment(tmp_path, (2,), "b", cartesian, "t000_seed=0_radio=high-rise")),
        str(_experiment(tmp_path, (2,), "c", suburban, "t001_seed=0_radio=suburban")),
    ]
    with pytest.raises(FileNotFoundError, match="reward=r2"):
        evaluate(paths, str(tmp_path / "o"), trial=["reward=r2", "radio=high-rise"], episodes=2)
    summary = evaluate(
        paths[:2], str(tmp_path / "o"), trial=["reward=r1", "radio=high-rise"], episodes=2
    )
    names = list(summary.policy)
    assert names[:2] == [
        "trained (a/t000_seed=0_reward=r1)",
        "trained (b/t000_seed=0_radio=high-rise)",
    ]
    assert names[2:] == list(REFERENCES)  # the action map is not the world: one set of references
    summary = evaluate(paths[::2], str(tmp_path / "o"), episodes=2)
    assert sum(n.startswith("hover (") for n in summary.policy) == 2
    assert "hover (suburban, r1)" in set(summary.policy)
    assert set(summary.radio) == {"high-rise", "suburban"} and set(summary.reward_fn) == {"r1"}


@pytest.mark.slow
def test_placements_summarise_each_and_all_with_the_worst_quadrant(tmp_path):
    exp = _experiment(tmp_path)
    out = str(tmp_path / "out")
    summary = evaluate(
        str(exp), out, episodes=2, seed=3, overrides=["env.max_steps=100"], placements=3
    )
    per = summary[summary.placement != "all"]
    assert sorted(per.placement.unique()) == [0, 1, 2]
    assert set(per.groupby("placement").size()) == {6}  # the policy and the five references
    assert (per.cluster_x.abs() <= 1900).all() and set(per.quadrant) <= {"NE", "NW", "SE", "SW"}
    fly = summary[(summary.policy == "fly-to-cluster") & (summary.placement == "all")].iloc[0]
    assert fly.near_at_end == 1.0  # fly-to reaches every placement's own cluster
    assert fly.delta_r == pytest.approx(per[per.policy == "fly-to-cluster"].delta_r.mean())
    q = per[per.policy == "fly-to-cluster"].groupby("quadrant").delta_r.mean()
    assert fly.worst_quadrant_delta_r == q.min() and fly.worst_quadrant == q.idxmin()
    traj = pd.read_parquet(tmp_path / "out" / "trajectories.parquet")
    centers = traj[traj.step == 0].groupby("placement")[["cluster_x", "cluster_y"]].nunique()
    assert (centers == 1).all().all()  # one centre per placement, recorded on every step
    from uavbs.system.evaluation import start_band_columns
    from uavbs.tools.evaluate import summary_table

    table = summary_table(summary)
    assert "worst quadrant" in table and "Δr by start" in table
    # over all placements a start band pools every episode that began in it
    mine = traj[traj.policy == "fly-to-cluster"]
    eps = mine.sort_values("step").groupby(["placement", "episode"])
    start, dr = eps.distance.first(), eps.delta_r.mean()
    far = start > 3000
    want = dr[far].mean() if far.any() else float("nan")
    assert fly[start_band_columns()[-1]] == pytest.approx(want, nan_ok=True)


def test_start_bands_hold_each_episodes_delta_r_by_its_first_slots_distance():
    from uavbs.system.evaluation import by_start_distance

    rows = []  # episode e starts at distance d_e and has Δr 0.1·e in every slot
    for e, d in enumerate([500.0, 1000.0, 1500.0, 2500.0, 2600.0, 3500.0]):
        rows += [
            {"episode": e, "step": t, "distance": d - 10 * t, "delta_r": 0.1 * e} for t in range(3)
        ]
    got = by_start_distance(pd.DataFrame(rows).sample(frac=1.0, random_state=0))
    assert list(got.values())[:3] == pytest.approx([0.05, 0.2, 0.35])  # ≤ 1 km holds 1000 m
    assert list(got.values())[3] == pytest.approx(0.5)
    empty = by_start_distance(pd.DataFrame(rows[:3]))
    assert np.isnan(list(empty.values())[1:]).all()


def test_a_policy_evaluated_with_another_belief_profile_than_it_trained_with_is_warned(tmp_path):
    from uavbs.sim.belief import profile_for

    cfg = TrialConfig.model_validate(
        {"env": {"max_steps": 20, "observe_belief": True}, "trpo": {"hidden_sizes": [8]}}
    )
    learner = TRPOLearner(13, 3, cfg.trpo, seed=0)
    path = tmp_path / "exp" / "tune" / "t000_seed=0" / "checkpoint_000000"
    state = {
        "iteration": 1,
        "env_steps": 0,
        "learner": learner.state_dict(),
        "workers": [],
        "config": cfg.model_dump_json(),
    }
    real = profile_for(cfg.env, math.hypot(8000.0, 8000.0)).digest()
    save_checkpoint(path, 1, state | {"belief_profile": real})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the same profile: no warning
        evaluate_checkpoint(path / "checkpoint_000001.pt", 1, 0, None)
    save_checkpoint(path, 2, state | {"iteration": 2, "belief_profile": "0123456789abcdef"})
    with pytest.warns(UserWarning, match="trained with belief profile 0123456789abcdef"):
        evaluate_checkpoint(path / "checkpoint_000002.pt", 1, 0, None)


def test_a_recurrent_policy_is_evaluated_with_its_state_carried_from_the_reset(tmp_path):
    from uavbs.system.sampler import Sampler

    cfg = TrialConfig.model_validate(
        {
            "env": {"max_steps": 30, "observe_odometry": True},
            "rollout": {"num_envs_per_worker": 2},
            "trpo": {
                "policy": "gru",
                "fvp": "double_backprop",
                "recurrent_size": 8,
                "hidden_sizes": [16],
                "batch_size": 60,
            },
        }
    )
    learner = TRPOLearner(15, 3, cfg.trpo, seed=0)
    exp = _experiment(tmp_path, iterations=(2,), cfg=cfg, obs_dim=15)
    sampler = Sampler.for_worker(cfg, 0)  # the trial's own evaluation path, same weights
    sampler.set_weights(learner.policy_state(), 0)
    want = sampler.evaluate(3, seed=5).to_pandas()
    _, got = evaluate_checkpoint(
        exp / "tune" / "t000_seed=0" / "checkpoint_000000" / "checkpoint_000002.pt", 3, 5, None
    )
    pd.testing.assert_series_equal(got.x, want.x)
    assert got.groupby("episode").step.max().eq(29).all()


def test_steering_flies_the_filters_controller_to_the_learned_posteriors_cell():
    cfg = TrialConfig.model_validate(
        {
            "env": {"max_steps": 20, "observe_odometry": True, "start": [-500.0, 200.0, 100.0]},
            "trpo": {"policy": "histogram", "fvp": "double_backprop", "hidden_sizes": [8]},
        }
    )
    env = UAVBSVectorEnv(3, config=cfg.env)
    policy = make_policy(*env_dims(env)[:2], cfg.trpo, env_dims(env)[2])
    cell = policy.cell
    k = 9 * cell.side + 9  # the centre of cell (9, 9): (0.375, 0.375)·L = 750 m on each axis
    policy.cell.prior.data[k] = 50.0  # the likelihood starts at 0: the posterior stays on cell k
    half = cfg.env.area_half_width
    for point in ("mode", "mean"):
        obs, _ = env.reset(seed=4)
        target = env.state.uav[:, :2] + cell.grid[k].double().numpy() * half
        act = posterior_steering(policy, env, point)
        for _ in range(12):
            was = env.state.uav.copy()
            obs, *_ = env.step(act(np.asarray(obs, np.float32)))
            moved, wanted = env.state.uav[:, :2] - was[:, :2], target - was[:, :2]
            left = np.hypot(*wanted.T).min()
            if left > 1.0:  # on its way: straight at the cell
                cos = (moved * wanted).sum(1) / np.hypot(*moved.T) / np.hypot(*wanted.T)
                np.testing.assert_allclose(cos, 1.0, atol=1e-6)
            if left > cfg.env.v_max * cfg.env.dt:  # and at full speed until the last slot
                speed = np.linalg.norm(env.state.uav - was, axis=1) / cfg.env.dt
                np.testing.assert_allclose(speed, cfg.env.v_max, rtol=1e-6)
            assert (env.state.uav[:, 2] >= was[:, 2]).all()  # climbing towards h_max
        # 1061 m at 100 m a slot, the climb taking part of the first: there by the 12th slot
        np.testing.assert_allclose(env.state.uav[:, :2], target, atol=1e-3)
        np.testing.assert_allclose(env.state.uav[:, 2], cfg.env.h_max)
    with pytest.raises(ConfigError, match="--steer: one of mode, mean"):
        posterior_steering(policy, env, "median")
    gru = make_policy(*env_dims(env)[:2], cfg.trpo.model_copy(update={"policy": "gru"}), 10)
    with pytest.raises(ConfigError, match="--steer: the policy has no posterior"):
        posterior_steering(gru, env, "mode")
