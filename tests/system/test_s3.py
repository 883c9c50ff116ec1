"""Results in a real S3-compatible server (moto's, on loopback, with credentials): train and
resume through `--storage s3://…`, fetch from there and report the fetched folder, configured
through the environment variables the README gives."""

import os
import signal
import time

import pandas as pd
import pytest
from helpers import run_uavbs, start_uavbs, stored_files, tiny_experiment

pytestmark = pytest.mark.ray


def test_train_resume_fetch_and_report_through_s3(s3, tmp_path):
    fs, env, bucket = s3
    storage = f"s3://{bucket}/runs"
    cfg = tmp_path / "ons3.yaml"
    cfg.write_text(tiny_experiment("ons3", 8, grid="  seed: [0]\n"))
    # a run killed after its first checkpoint reached the bucket ...
    proc = start_uavbs("train", cfg, "--storage", storage, env=env, start_new_session=True)
    tune = f"{bucket}/runs/ons3/tune"
    try:
        deadline = time.time() + 300
        while time.time() < deadline and not any(
            "checkpoint_" in f for f in stored_files(fs, tune)
        ):
            time.sleep(0.3)
        assert any("checkpoint_" in f for f in stored_files(fs, tune)), (
            "no checkpoint in S3 in 300 s"
        )
        assert proc.poll() is None, "the trial finished before it could be interrupted"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    # ... resumes from the bucket, with no row lost or twice
    resumed = run_uavbs("train", cfg, "--storage", storage, "--resume", env=env)
    assert resumed.returncode == 0, resumed.stdout[-2000:] + resumed.stderr[-3000:]
    assert "1/1 trials finished" in resumed.stdout
    files = stored_files(fs, f"{bucket}/runs/ons3")
    for part in ("config.yaml", "trials.parquet", "metrics/", "trajectories/", "checkpoint_"):
        assert any(part in f for f in files), (part, files)
    ours = [f for f in files if not f.startswith("tune/")]  # Tune keeps hidden markers of its own
    assert not any(f.endswith(".tmp") or "/." in f or f.startswith(".") for f in ours), ours
    # fetch to a local folder, and report from it
    fetched = run_uavbs("fetch", "ons3", "--storage", storage, "--to", tmp_path / "local", env=env)
    assert fetched.returncode == 0, fetched.stderr[-3000:]
    m = pd.read_parquet(tmp_path / "local" / "ons3" / "metrics")
    assert sorted(m.iteration) == list(range(1, 9))
    trials = pd.read_parquet(tmp_path / "local" / "ons3" / "trials.parquet")
    assert trials.status.tolist() == ["TERMINATED"]
    report = run_uavbs(
        "report",
        str(tmp_path / "local" / "ons3"),
        "--out",
        str(tmp_path / "rep"),
        "--oracle-draws",
        "1",
        "--reference-episodes",
        "1",
        env=env,
    )
    assert report.returncode == 0, report.stderr[-3000:]
    assert (tmp_path / "rep").is_dir() and any((tmp_path / "rep").iterdir())


def test_a_table_whose_writer_fails_midway_leaves_the_old_object(s3, monkeypatch):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from uavbs.system import results

    fs, bucket = s3.fs, s3.bucket
    path = f"{bucket}/atomic/table.parquet"
    results.write_atomic(fs, path, pa.table({"a": [1, 2]}))
    write_table = pq.write_table

    def half_then_fail(table, where, filesystem=None, **kw):  # a writer that dies halfway
        sink = pa.BufferOutputStream()
        write_table(table, sink, **kw)
        half = sink.getvalue().to_pybytes()[:100]
        if filesystem is None:
            where.write(half)
        else:
            with filesystem.open_output_stream(where) as f:
                f.write(half)
        raise RuntimeError("the writer died")

    monkeypatch.setattr(results.pq, "write_table", half_then_fail)
    with pytest.raises(RuntimeError, match="the writer died"):
        results.write_atomic(fs, path, pa.table({"a": [3, 4, 5]}))
    monkeypatch.undo()
    assert pq.read_table(path, filesystem=fs).column("a").to_pylist() == [1, 2]  # the old one
