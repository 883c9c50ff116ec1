"""`uavbs export`: finished trials in a compact folder that report and evaluate read, pooled."""

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import torch
import yaml

from uavbs.config import ExperimentConfig, TrialConfig
from uavbs.learn.trpo import TRPOLearner
from uavbs.system.checkpoint import CheckpointError, load_policy, save_checkpoint
from uavbs.system.export import KEPT_FLOATS, export_experiment, trial_key
from uavbs.system.results import ResultsError, TrialWriter, write_atomic, write_trials
from uavbs.tools.evaluate import evaluate, find_checkpoints
from uavbs.tools.report import load

ITERATIONS = 6


def _make(root, seeds=(0, 1), grid_index=None, name="exp", max_kl=0.02, unfinished=()):
    import pyarrow as pa
    import pyarrow.fs as pafs

    exp = ExperimentConfig(name=name, trpo={"iterations": ITERATIONS, "max_kl": max_kl})
    (root / name).mkdir(parents=True, exist_ok=True)
    config = yaml.safe_dump({**exp.model_dump(mode="json"), "grid": {"seed": list(seeds)}})
    write_atomic(pafs.LocalFileSystem(), str(root / name / "config.yaml"), config.encode())
    trials = {}
    for i, seed in enumerate(seeds):
        idx = grid_index[i] if grid_index else i
        tid = f"t{idx:03d}_seed={seed}"
        cfg = TrialConfig.model_validate(
            {
                "seed": seed,
                "trpo": {"iterations": ITERATIONS, "hidden_sizes": [16], "max_kl": max_kl},
            }
        )
        cols = {"trial_id": tid, "seed": seed, "radio": "high-rise", "reward_fn": "r1"}
        writer = TrialWriter(str(root), name, tid, cols)
        last = ITERATIONS - 2 if seed in unfinished else ITERATIONS
        rng = np.random.default_rng(seed)
        for it in range(1, last + 1):
            writer.add_row(
                {"iteration": it, "env_steps": 10_000 * it, "trpo_accepted": True}
                | {k: float(rng.normal()) for k in (*KEPT_FLOATS, "trpo_time_gae", "time_sample")}
            )
            if it % 3 == 0:
                batch = pa.RecordBatch.from_pydict(
                    {
                        "episode": pa.array([0, 0], pa.int32()),
                        "step": pa.array([0, 1], pa.int32()),
                        "x": pa.array([1.0, 2.0], pa.float32()),
                    }
                )
                writer.add_eval(it, batch)
                writer.flush()
                learner = TRPOLearner(10, 3, cfg.trpo, seed=seed)
                state = {
                    "iteration": it,
                    "env_steps": 10_000 * it,
                    "learner": learner.state_dict(),
                    "workers": [],
                    "config": cfg.model_dump_json(),
                }
                save_checkpoint(root / name / "tune" / tid / f"checkpoint_{it // 3:06d}", it, state)
        trials[tid] = {
            **{k: v for k, v in cols.items() if k != "trial_id"},
            "status": "INTERRUPTED" if seed in unfinished else "TERMINATED",
            "iteration": last,
            "config": cfg.model_dump_json(),
        }
    write_trials(str(root), name, trials)
    return root / name


@pytest.mark.slow
def test_export_keeps_finished_trials_compact_and_report_and_evaluate_read_it(tmp_path):
    _make(tmp_path / "store", seeds=(0, 1, 2), unfinished=(2,))
    done = export_experiment(str(tmp_path / "store"), "exp", str(tmp_path / "runs")).trials
    assert done == ["t000_seed=0", "t001_seed=1"]  # the INTERRUPTED trial stays behind
    out = tmp_path / "runs" / "exp"
    assert sorted(p.name for p in (out / "policies").iterdir()) == [
        "t000_seed=0.pt",
        "t001_seed=1.pt",
    ]
    m = pq.read_table(out / "metrics" / "t000_seed=0-000001-000006.parquet")
    assert m["iteration"].to_pylist() == list(range(1, ITERATIONS + 1))
    assert "time_sample" not in m.column_names and "trpo_accepted" in m.column_names
    assert str(m.schema.field("delta_r").type) == "float"  # float32
    src = pd.read_parquet(tmp_path / "store" / "exp" / "metrics")
    src = src[src.trial_id == "t000_seed=0"].sort_values("iteration")
    np.testing.assert_allclose(m["delta_r"].to_numpy(), src.delta_r, rtol=1e-7)
    trials = pd.read_parquet(out / "trials.parquet")
    assert sorted(trials.trial_id) == done and set(trials.status) == {"TERMINATED"}
    assert (out / "trajectories" / "t000_seed=0-000006.parquet").is_file()
    policy = torch.load(out / "policies" / "t000_seed=0.pt", weights_only=True)
    assert policy["iteration"] == ITERATIONS and "trunk.0.weight" in policy["policy"]
    # evaluate and report read the export folder like a storage folder
    assert find_checkpoints(str(out), None, None) == {
        "t000_seed=0": out / "policies" / "t000_seed=0.pt",
        "t001_seed=1": out / "policies" / "t001_seed=1.pt",
    }
    with pytest.raises(CheckpointError, match="final policy only"):
        find_checkpoints(str(out), None, 3)
    summary = evaluate(str(out), str(tmp_path / "ev"), trial="seed=1", episodes=1)
    assert summary.policy.iloc[0] == "trained (t001_seed=1)"
    metrics, traj = load([str(tmp_path / "runs")], finished_only=True)
    assert sorted(metrics.trial_id.unique()) == done and set(traj.iteration) == {ITERATIONS}


def test_exports_of_parts_of_a_grid_pool_and_a_trial_counts_once(tmp_path):
    # machine A ran seeds 0-1 (grid indexes 0, 1); machine B ran seed 1 and 2 alone
    # (`--set grid.seed=[1, 2]`: indexes 0, 1); seed 1 is the same trial under two ids
    _make(tmp_path / "a", seeds=(0, 1))
    _make(tmp_path / "b", seeds=(1, 2))
    runs = str(tmp_path / "runs")
    export_experiment(str(tmp_path / "a"), "exp", runs)
    export_experiment(str(tmp_path / "b"), "exp", runs)
    out = tmp_path / "runs" / "exp"
    ids = sorted(pd.read_parquet(out / "trials.parquet").trial_id)
    assert ids == ["t000_seed=0", "t000_seed=1", "t001_seed=2"]  # seed 1 once, the newer export
    assert sorted(p.stem for p in (out / "policies").iterdir()) == ids
    assert len(list((out / "metrics").iterdir())) == 3
    metrics, _ = load([runs, str(tmp_path / "a"), str(tmp_path / "b")])
    assert sorted(metrics.seed.unique()) == [0, 1, 2]
    assert metrics.groupby("seed").size().tolist() == [ITERATIONS] * 3  # each trial counts once
    assert trial_key("t012_seed=1_reward=r2") == "seed=1_reward=r2"


def test_export_refuses_another_config_and_a_missing_checkpoint_before_writing(tmp_path):
    _make(tmp_path / "a", seeds=(0,))
    _make(tmp_path / "b", seeds=(1,), max_kl=0.05)
    runs = str(tmp_path / "runs")
    export_experiment(str(tmp_path / "a"), "exp", runs)
    # an export made by an older uavbs lacks fields added since (at their defaults): the same config
    old = tmp_path / "runs" / "exp" / "config.yaml"
    text = yaml.safe_load(old.read_text())
    del text["trpo"]["max_nonfinite_updates"]
    old.write_text(yaml.safe_dump(text))
    _make(tmp_path / "a2", seeds=(5,))
    export_experiment(str(tmp_path / "a2"), "exp", runs)
    before = sorted(p.relative_to(tmp_path) for p in (tmp_path / "runs").rglob("*"))
    with pytest.raises(
        ResultsError, match=r"config.yaml: the trials there ran another config .* trpo\.max_kl"
    ):
        export_experiment(str(tmp_path / "b"), "exp", runs)
    _make(tmp_path / "c", seeds=(2,))
    for f in (tmp_path / "c" / "exp" / "tune").rglob("checkpoint_000006.pt"):
        f.unlink()
    with pytest.raises(ResultsError, match="no checkpoint of the final iteration 6"):
        export_experiment(str(tmp_path / "c"), "exp", runs)
    with pytest.raises(ResultsError, match="a storage folder or a carry"):
        export_experiment(str(tmp_path / "a2"), "exp", str(tmp_path / "c"))
    assert sorted(p.relative_to(tmp_path) for p in (tmp_path / "runs").rglob("*")) == before
    _make(tmp_path / "d", seeds=(3,), unfinished=(3,))
    with pytest.raises(ResultsError, match="no trial has finished"):
        export_experiment(str(tmp_path / "d"), "exp", runs)
    with pytest.raises(ResultsError, match="not an experiment folder"):
        export_experiment(str(tmp_path / "d"), "nothing", runs)
    bad = tmp_path / "bad.pt"
    torch.save({"policy": {}}, bad)
    with pytest.raises(CheckpointError, match="malformed checkpoint"):
        load_policy(bad)


def _radio_config(folder):
    """A "radio" experiment file (seeds 0-1 × two radios) whose high-rise points are `_make`'s
    trials: the same trial config under other ids."""
    radio = folder / "radio.yaml"
    radio.write_text(
        yaml.safe_dump(
            {
                "name": "radio",
                "trpo": {"iterations": ITERATIONS, "hidden_sizes": [16]},
                "grid": {"seed": [0, 1], "env.radio": ["high-rise", "suburban"]},
            },
            sort_keys=False,
        )
    )
    return radio


def test_export_as_another_experiment_takes_the_trials_that_are_its_grid_points(tmp_path):
    # "reward" ran seeds 0-1 in high-rise; "radio" (seeds 0-1 × two radios) has the same trial
    # config at its high-rise points: those trials are its trials too, under its ids
    _make(tmp_path / "a", seeds=(0, 1), name="reward")
    radio = _radio_config(tmp_path)
    runs = str(tmp_path / "runs")
    exported = export_experiment(str(tmp_path / "a"), "reward", runs, as_config=str(radio))
    assert exported.folder == tmp_path / "runs" / "radio"
    done = exported.trials
    assert done == ["t000_seed=0_radio=high-rise", "t002_seed=1_radio=high-rise"]
    out = tmp_path / "runs" / "radio"
    trials = pd.read_parquet(out / "trials.parquet").set_index("trial_id")
    assert list(trials.exported_from) == ["reward/t000_seed=0", "reward/t001_seed=1"]
    assert list(trials["env.radio"]) == ["high-rise"] * 2
    metrics, _ = load([str(out)])
    assert set(metrics.trial_id) == set(done) and set(metrics["env.radio"]) == {"high-rise"}
    assert metrics.groupby("trial_id").size().tolist() == [ITERATIONS] * 2
    assert sorted(find_checkpoints(str(out), None, None)) == done  # the policies, new ids
    # a config none of whose grid points any trial ran: refused, nothing written
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump({"name": "other", "trpo": {"max_kl": 0.05}}))
    before = sorted(p.relative_to(tmp_path) for p in (tmp_path / "runs").rglob("*"))
    with pytest.raises(ResultsError, match=r"other.yaml: no grid point has the trial config"):
        export_experiment(str(tmp_path / "a"), "reward", runs, as_config=str(other))
    assert sorted(p.relative_to(tmp_path) for p in (tmp_path / "runs").rglob("*")) == before


def test_an_export_folder_can_be_exported_again_as_another_experiment(tmp_path):
    # "reward" exported to runs/ (its storage gone) is the source of radio's high-rise trials
    _make(tmp_path / "store", seeds=(0, 1), name="reward")
    runs = tmp_path / "runs"
    export_experiment(str(tmp_path / "store"), "reward", str(runs))
    radio = _radio_config(tmp_path)
    done = export_experiment(str(runs), "reward", str(runs), as_config=str(radio)).trials
    assert done == ["t000_seed=0_radio=high-rise", "t002_seed=1_radio=high-rise"]
    for new, old in zip(done, ("t000_seed=0", "t001_seed=1"), strict=True):
        ours, theirs = (
            load_policy(runs / e / "policies" / f"{t}.pt")
            for e, t in (("radio", new), ("reward", old))
        )
        assert ours["iteration"] == theirs["iteration"] == ITERATIONS
        for key, value in theirs["policy"].items():
            assert torch.equal(ours["policy"][key], value)
    metrics, _ = load([str(runs / "radio")])
    assert metrics.groupby("trial_id").size().tolist() == [ITERATIONS] * 2
    # an export folder whose policy is gone: refused, naming the file it looked for
    (runs / "reward" / "policies" / "t001_seed=1.pt").unlink()
    with pytest.raises(ResultsError, match=r"policies/t001_seed=1.pt"):
        export_experiment(str(runs), "reward", str(tmp_path / "other"), as_config=str(radio))
    assert not (tmp_path / "other").exists()
