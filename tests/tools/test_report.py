"""`uavbs report` on synthetic parquet whose claims are known: figures, summary, verdicts."""

import numpy as np
import pandas as pd
import pytest

from uavbs.tools.report import write_report


def _experiment(root, name, groups, iterations=20):
    rows, traj = [], []
    rng = np.random.default_rng(0)
    for (radio, reward, means), seed in ((g, s) for g in groups for s in range(3)):
        tid = f"{radio}-{reward}-{seed}"
        for it in range(1, iterations + 1):
            row = {
                "trial_id": tid,
                "seed": seed,
                "radio": radio,
                "reward_fn": reward,
                "iteration": it,
            }
            for k, v in means.items():
                row[k] = v * (1 + 0.01 * rng.normal())
            row["distance"] = (
                means["distance"] * (2 - it / iterations) * (1 + 0.01 * rng.normal())
            )  # falls
            for k in ("trpo_kl", "trpo_accepted", "trpo_entropy", "trpo_explained_variance"):
                row[k] = 0.01
            rows.append(row)
        for step in range(10):
            traj.append(
                {
                    "trial_id": tid,
                    "radio": radio,
                    "reward_fn": reward,
                    "iteration": iterations,
                    "episode": 0,
                    "step": step,
                    "x": 100.0 * step,
                    "y": 0.0,
                    "h": 80.0,
                }
            )
    (root / name / "metrics").mkdir(parents=True)
    (root / name / "trajectories").mkdir()
    pd.DataFrame(rows).to_parquet(root / name / "metrics" / "part.parquet")
    pd.DataFrame(traj).to_parquet(root / name / "trajectories" / "part.parquet")


BASE = {
    "reward": 10.0,
    "speed_violation": 0.01,
    "angle_violation": 0.01,
    "boundary_violation": 0.05,
    "log_sum_snr": 10.0,
    "speed": 30.0,
    "h": 90.0,
    "distance": 1000.0,
    "delta_r": 0.42,
    "sum_rate": 12.0,
    "heuristic_sum_rate": 29.0,
}


@pytest.mark.slow
def test_report_figures_summary_and_claims(tmp_path):
    r2 = {**BASE, "boundary_violation": 0.2, "speed": 20.0}
    _experiment(tmp_path, "reward", [("high-rise", "r1", BASE), ("high-rise", "r2", r2)])
    sub = {
        **BASE,
        "reward": 15.0,
        "log_sum_snr": 12.0,
        "sum_rate": 15.0,
        "h": 80.0,
        "distance": 1200.0,
    }
    _experiment(tmp_path, "radio", [("high-rise", "r1", BASE), ("suburban", "r1", sub)])
    summary = write_report([str(tmp_path)], str(tmp_path / "out"), smooth=1, oracle_draws=1)
    for exp in ("reward", "radio"):
        for fig in ("fig1", "fig2", "trpo", "trajectories"):
            assert (tmp_path / "out" / f"{exp}-{fig}.png").stat().st_size > 10_000
    text = summary.read_text()
    assert "| reward | high-rise | r1 | 3 | 20 |" in text
    verdicts = {
        line.split(" | ")[0].lstrip("| "): line.rsplit(" | ", 1)[1].rstrip(" |")
        for line in text.splitlines()
        if line.startswith("| ") and line.count(" | ") == 2
    }
    assert verdicts["r1 and r2 reach similar average reward (high-rise)"] == "holds"
    assert (
        verdicts["r1 keeps the search-area boundary better (boundary violation: r2 vs r1)"]
        == "holds"
    )
    assert verdicts["r1 flies faster than r2"] == "holds"
    assert verdicts["r1 approaches the cluster (distance falls during training)"] == "holds"
    assert verdicts["Δr ≈ 0.4 under r1 (high-rise)"] == "holds"
    assert verdicts["suburban earns more reward than high-rise (r1)"] == "holds"
    assert verdicts["suburban flies higher than high-rise"] == "does not hold"
    assert verdicts["suburban stays farther from the cluster centre"] == "holds"
    assert verdicts["Δr ≈ 0.6 in suburban"] == "does not hold"
    # the reference policies: a table, and where the agent stands in the claims about Δr
    assert "| reward | high-rise | r1 | hover |" in text and "| fly-to-cluster |" in text
    dr = next(line for line in text.splitlines() if line.startswith("| Δr ≈ 0.4 under r1"))
    assert "hover 0.4" in dr and "fly-to 0.9" in dr and "of the way" in dr
    csv = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert {"heuristic_expected_sum_rate", "oracle_expected_sum_rate", "delta_r_mean"} <= set(
        csv.columns
    )
    assert (csv.oracle_expected_sum_rate >= csv.heuristic_expected_sum_rate).all()


@pytest.mark.slow
def test_one_seed_per_group_gives_no_verdict(tmp_path):
    # the README's smoke run has one seed per group: no t-test is possible, so no verdict
    rows = []
    for radio, reward, means in (
        ("high-rise", "r1", BASE),
        ("high-rise", "r2", {**BASE, "speed": 20.0}),
    ):
        for it in range(1, 6):
            rows.append(
                {
                    "trial_id": f"{radio}-{reward}",
                    "seed": 0,
                    "radio": radio,
                    "reward_fn": reward,
                    "iteration": it,
                    **means,
                }
            )
    (tmp_path / "one" / "metrics").mkdir(parents=True)
    pd.DataFrame(rows).to_parquet(tmp_path / "one" / "metrics" / "part.parquet")
    text = write_report(
        [str(tmp_path / "one")], str(tmp_path / "out"), smooth=1, oracle_draws=1
    ).read_text()
    claim = next(line for line in text.splitlines() if line.startswith("| r1 flies faster than r2"))
    assert "no test possible" in claim and "holds" not in claim and "t = " not in claim


def test_zero_spread_gives_no_verdict():
    from uavbs.tools.claims import GroupStat, _compare

    same = GroupStat(5.0, 0.0, 3)
    text, verdict = _compare(GroupStat(6.0, 0.0, 3), same, ">")
    assert verdict.startswith("no test possible") and "t = " not in text


def test_finished_only_keeps_the_trials_that_ran_all_their_iterations(tmp_path):
    import pytest

    from uavbs.system.results import ResultsError
    from uavbs.tools.report import load

    _experiment(tmp_path, "grid", [("high-rise", "r1", BASE)])
    ids = [f"high-rise-r1-{s}" for s in range(3)]
    statuses = ["TERMINATED", "INTERRUPTED", "RUNNING"]
    trials = pd.DataFrame({"trial_id": ids, "status": statuses})
    trials.to_parquet(tmp_path / "grid" / "trials.parquet")
    m, t = load([str(tmp_path / "grid")], finished_only=True)
    assert set(m.trial_id) == set(t.trial_id) == {ids[0]}
    assert len(load([str(tmp_path / "grid")])[0].trial_id.unique()) == 3  # the default: all
    trials.assign(status="INTERRUPTED").to_parquet(tmp_path / "grid" / "trials.parquet")
    with pytest.raises(ResultsError, match="no trial has finished"):
        load([str(tmp_path / "grid")], finished_only=True)


def test_a_trial_in_two_sources_counts_once_from_the_longer(tmp_path):
    from uavbs.tools.report import load

    _experiment(tmp_path / "storage", "grid", [("high-rise", "r1", BASE)], iterations=20)
    _experiment(tmp_path / "fetched", "grid", [("high-rise", "r1", BASE)], iterations=12)
    alone, _ = load([str(tmp_path / "storage" / "grid")])
    for paths in (["storage", "fetched"], ["fetched", "storage"], ["storage", "storage"]):
        m, t = load([str(tmp_path / p / "grid") for p in paths])
        assert len(m) == len(alone) == 3 * 20 and m.iteration.max() == 20
        assert len(t) == 3 * 10  # the trajectories of the same source
        pd.testing.assert_frame_equal(
            m.sort_values(["trial_id", "iteration"]).reset_index(drop=True),
            alone.sort_values(["trial_id", "iteration"]).reset_index(drop=True),
        )


def test_approaching_means_ending_nearer_than_hovering_at_the_start():
    from uavbs.tools.claims import _approach_verdict
    from uavbs.tools.references import FLY_TO, HOVER

    refs = pd.DataFrame({"distance": [2132.0, 56.0]}, index=[HOVER, FLY_TO])
    assert _approach_verdict(824.0, 1572.0, refs) == "holds"
    # falls from a flight to the wall (2980 m) but ends farther than where it started
    verdict = _approach_verdict(2450.0, 2980.0, refs)
    assert verdict.startswith("does not hold") and "2132 m" in verdict
    assert _approach_verdict(2500.0, 2400.0, refs) == "does not hold"
    assert _approach_verdict(2450.0, 2980.0, None) == "holds"  # no reference to compare with


def test_an_env_other_than_uavbs_gets_its_returns_without_uav_references(tmp_path):
    # three Hopper-v5 trials were labelled "high-rise r1" and drawn beside hover and fly-to
    rows = [
        {
            "trial_id": f"t00{s}_seed={s}",
            "seed": s,
            "radio": "high-rise",
            "reward_fn": "r1",
            "iteration": it,
            "episode_return": 100.0 * it + s,
            "delta_r": float("nan"),
        }
        for s in range(3)
        for it in range(1, 21)
    ]
    (tmp_path / "hopper" / "metrics").mkdir(parents=True)
    pd.DataFrame(rows).to_parquet(tmp_path / "hopper" / "metrics" / "part.parquet")
    text = write_report([str(tmp_path / "hopper")], str(tmp_path / "out")).read_text()
    assert "| hopper | 3 | 20 | 1951 ± 1 |" in text  # iterations 19-20: 1950 + seed
    assert "high-rise" not in text and "hover" not in text and "claim" not in text
    assert (tmp_path / "out" / "returns.png").stat().st_size > 5_000
