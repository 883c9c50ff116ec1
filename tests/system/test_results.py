"""The parquet results layer: atomic chunks, truncation on resume, fetch, URIs."""

import pandas as pd
import pyarrow as pa
import pytest

from uavbs.system.results import TrialWriter, fetch_experiment, read_table


def _eval_batch(n=3):
    return pa.RecordBatch.from_pydict({"episode": [0] * n, "step": list(range(n)), "x": [1.0] * n})


@pytest.mark.parametrize("uri", [False, True])
def test_writer_flush_truncate_and_fetch(tmp_path, uri):
    storage = f"file://{tmp_path}/store" if uri else str(tmp_path / "store")
    w = TrialWriter(storage, "exp", "t000_seed=0", {"trial_id": "t000_seed=0", "seed": 0})
    other = TrialWriter(storage, "exp", "t001_seed=1", {"trial_id": "t001_seed=1", "seed": 1})
    for it in range(1, 7):
        w.add_row({"iteration": it, "reward": float(it)})
        other.add_row({"iteration": it, "reward": -float(it)})
        if it % 2 == 0:
            w.add_eval(it, _eval_batch())
            w.flush()
            other.flush()
    m = read_table(storage, "exp", "metrics").to_pandas()
    assert len(m) == 12 and set(m.columns) >= {"trial_id", "seed", "iteration", "reward"}
    w.truncate_after(2)  # a resume from the iteration-2 checkpoint (chunks end at checkpoints)
    m = read_table(storage, "exp", "metrics").to_pandas()
    assert sorted(m[m.seed == 0].iteration) == [1, 2]
    assert sorted(m[m.seed == 1].iteration) == list(range(1, 7))  # the other trial is untouched
    t = read_table(storage, "exp", "trajectories").to_pandas()
    assert set(t.iteration) == {2} and set(t.trial_id) == {"t000_seed=0"}
    root = tmp_path / "store" / "exp"
    (root / "metrics" / ".half-written.parquet.tmp").write_bytes(
        b"PAR1 garbage"
    )  # a writer mid-flight
    (root / "tune").mkdir()
    (root / "tune" / "state.json").write_text("{}")
    n = fetch_experiment(storage, "exp", str(tmp_path / "local"))
    local = tmp_path / "local" / "exp"
    assert n == len([p for p in local.rglob("*") if p.is_file()])
    assert not (local / "tune").exists() and not list(local.rglob(".*"))
    assert len(pd.read_parquet(local / "metrics")) == len(m)


def test_fetch_of_a_missing_experiment_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no experiment 'nope'"):
        fetch_experiment(str(tmp_path), "nope", str(tmp_path / "out"))


def test_a_table_of_rows_keeps_every_key_of_every_row():
    from uavbs.system.results import rows_to_table

    table = rows_to_table([{"a": 1}, {"a": 2, "retries": 1}, {"b": "x"}])
    assert table.column_names == ["a", "retries", "b"]
    assert table.to_pylist()[1] == {"a": 2, "retries": 1, "b": None}


def test_a_table_of_files_with_different_columns_has_all_of_them(tmp_path):
    import pyarrow.parquet as pq

    from uavbs.system.results import read_table

    (tmp_path / "e" / "metrics").mkdir(parents=True)
    pq.write_table(pa.table({"iteration": [1], "a": [0.5]}), tmp_path / "e/metrics/0.parquet")
    pq.write_table(
        pa.table({"iteration": [2], "a": [None], "node": ["n1"]}),
        tmp_path / "e/metrics/1.parquet",
    )
    got = read_table(str(tmp_path), "e", "metrics").to_pandas().sort_values("iteration")
    assert list(got.columns) == ["iteration", "a", "node"]
    assert got.node.isna().tolist() == [True, False] and got.node.iloc[1] == "n1"
    assert got.a.iloc[0] == 0.5
