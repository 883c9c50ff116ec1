"""The benchmarks run and report consistent numbers (their speed targets are not tested here)."""

from uavbs.tools import bench, bench_trpo


def test_bench_env_rows_are_consistent(capsys):
    rows = bench.bench_env(batch_sizes=(1, 8), loop_envs=2, repeats=1)
    assert [r["mode"] for r in rows] == ["vector", "vector", "loop of single envs"]
    for r in rows[:2]:
        assert r["steps_per_s"] > 0 and r["step_us"] > 0 and r["draws_us"] > 0
    bench.print_env_table(rows)
    out = capsys.readouterr().out
    assert "| vector | 8 |" in out and "of which random inputs" in out


def test_learning_summary_pairs_seeds_and_gives_a_t_interval():
    # two implementations on 3 seeds, uavbs = sb3 + (10, 20, 30) at every iteration: the paired
    # difference is 20 with std 10, so the 95% interval is 20 ± t·10/√3 with Student's t at 2
    # degrees of freedom in closed form, t_p = (2p − 1)/√(2p(1 − p)) = 4.3027 for p = 0.975
    import pandas as pd

    from uavbs.tools.bench_learning import summarise

    rows = []
    for seed, offset in enumerate((10.0, 20.0, 30.0)):
        for it in range(1, 11):
            base = 100.0 * seed + it
            for impl, ret in (("sb3-contrib", base), ("uavbs", base + offset)):
                rows.append(
                    {
                        "task": "T",
                        "impl": impl,
                        "seed": seed,
                        "iteration": it,
                        "episode_return": ret,
                    }
                )
    table = summarise(pd.DataFrame(rows))
    line = next(x for x in table.splitlines() if x.startswith("| T | uavbs |"))
    p = 0.975
    half = (2 * p - 1) / (2 * p * (1 - p)) ** 0.5 * 10.0 / 3**0.5
    assert f"+20.0 [{20 - half:+.1f}, {20 + half:+.1f}]" in line
    assert line.count("+20.0 [") == 2  # final and all iterations: the offset is the same in both


def test_learning_interval_uses_student_t_beyond_ten_seeds():
    # 12 seeds: the interval uses t(11) = 2.201, not the normal 1.96
    import pandas as pd

    from uavbs.tools.bench_learning import summarise

    offsets = [10.0, 30.0] * 6  # paired differences: mean 20, std 10.445
    rows = [
        {
            "task": "T",
            "impl": impl,
            "seed": seed,
            "iteration": it,
            "episode_return": ret + (off if impl == "uavbs" else 0),
        }
        for seed, off in enumerate(offsets)
        for it in range(1, 6)
        for impl, ret in (("sb3-contrib", 0.0), ("uavbs", 0.0))
    ]
    line = next(
        x for x in summarise(pd.DataFrame(rows)).splitlines() if x.startswith("| T | uavbs |")
    )
    half = 2.200985 * pd.Series(offsets).std() / 12**0.5
    assert f"+20.0 [{20 - half:+.1f}, {20 + half:+.1f}]" in line


def test_learning_summary_pairs_bf16_with_its_float32_twin():
    import pandas as pd

    from uavbs.tools.bench_learning import summarise

    rows = [
        {"task": "T", "impl": impl, "seed": seed, "iteration": it, "episode_return": ret}
        for seed in range(3)
        for it in range(1, 11)
        for impl, ret in (("uavbs", 50.0 * seed + it), ("uavbs (bf16)", 50.0 * seed + it - 2))
    ]
    line = next(x for x in summarise(pd.DataFrame(rows)).splitlines() if "− uavbs |" in x)
    assert line.startswith("| T | uavbs (bf16) − uavbs | 3 |")
    # the same shift in every seed: a zero-width interval, at the end and over all iterations
    assert line.count("-2.0 [-2.0, -2.0]") == 2


def test_every_trpo_bench_row_is_a_valid_trial_config():
    for _, extra in bench_trpo.trpo_variants():
        rest = {k: v for k, v in extra.items() if k != "env"}
        cfg = bench_trpo.paper_trial(extra.get("env"), **rest)
        assert cfg.trpo.batch_size == 10_000
