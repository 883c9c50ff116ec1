"""The benchmarks run and report consistent numbers (their speed targets are not tested here)."""

from uavbs import bench


def test_bench_env_rows_are_consistent(capsys):
    rows = bench.bench_env(batch_sizes=(1, 8), loop_envs=2, repeats=1)
    assert [r["mode"] for r in rows] == ["vector", "vector", "loop of single envs"]
    for r in rows[:2]:
        assert r["steps_per_s"] > 0
        # the random inputs are a part of the step, measured with the same calls
        assert 0 < r["draws_us"] < r["step_us"]
        assert abs(r["step_us"] - 1e6 * r["batch"] / r["steps_per_s"]) < 1e-6 * r["step_us"]
    bench.print_env_table(rows)
    out = capsys.readouterr().out
    assert "| vector | 8 |" in out and "of which random inputs" in out
