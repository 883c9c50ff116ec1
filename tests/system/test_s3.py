"""Results in a real S3-compatible server (moto's, on loopback, with credentials): train and
resume through `--storage s3://…`, fetch from there and report the fetched folder, configured
through the environment variables the README gives."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pyarrow.fs as pafs
import pytest
from helpers import tiny_experiment

pytestmark = pytest.mark.ray
BIN = Path(sys.executable).parent
BUCKET = "uavbs-results"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def s3():
    """A moto S3 server and the environment every uavbs process (and Ray's) reads it from."""
    port = _free_port()
    server = subprocess.Popen(
        [str(BIN / "moto_server"), "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    env = {
        "AWS_ACCESS_KEY_ID": "uavbs-test",
        "AWS_SECRET_ACCESS_KEY": "uavbs-test-secret",
        "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}",
    }
    try:
        deadline = time.time() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if time.time() > deadline:
                    raise RuntimeError("moto_server did not listen within 60 s") from None
                time.sleep(0.2)
        fs = pafs.S3FileSystem(
            access_key=env["AWS_ACCESS_KEY_ID"],
            secret_key=env["AWS_SECRET_ACCESS_KEY"],
            endpoint_override=f"127.0.0.1:{port}",
            scheme="http",
            region="us-east-1",
            allow_bucket_creation=True,
        )
        fs.create_dir(BUCKET)
        yield fs, env
    finally:
        os.killpg(server.pid, signal.SIGKILL)
        server.wait()


def _uavbs(env, *args, timeout=600, popen=False):
    full = {**os.environ, "RAY_ADDRESS": "", "PYTHONUNBUFFERED": "1", **env}
    cmd = [sys.executable, "-m", "uavbs.tools.cli", *args]
    if popen:
        return subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=full, start_new_session=True
        )
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=full)


def _files(fs, path):
    if fs.get_file_info(path).type == pafs.FileType.NotFound:
        return []
    return sorted(
        i.path[len(path) + 1 :]
        for i in fs.get_file_info(pafs.FileSelector(path, recursive=True))
        if i.type == pafs.FileType.File
    )


def test_train_resume_fetch_and_report_through_s3(s3, tmp_path):
    fs, env = s3
    storage = f"s3://{BUCKET}/runs"
    cfg = tmp_path / "ons3.yaml"
    cfg.write_text(tiny_experiment("ons3", 8, grid="  seed: [0]\n"))
    # a run killed after its first checkpoint reached the bucket ...
    proc = _uavbs(env, "train", str(cfg), "--storage", storage, popen=True)
    tune = f"{BUCKET}/runs/ons3/tune"
    try:
        deadline = time.time() + 300
        while time.time() < deadline and not any("checkpoint_" in f for f in _files(fs, tune)):
            time.sleep(0.3)
        assert any("checkpoint_" in f for f in _files(fs, tune)), "no checkpoint in S3 in 300 s"
        assert proc.poll() is None, "the trial finished before it could be interrupted"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    # ... resumes from the bucket, with no row lost or twice
    resumed = _uavbs(env, "train", str(cfg), "--storage", storage, "--resume")
    assert resumed.returncode == 0, resumed.stdout[-2000:] + resumed.stderr[-3000:]
    assert "1/1 trials finished" in resumed.stdout
    files = _files(fs, f"{BUCKET}/runs/ons3")
    for part in ("config.yaml", "trials.parquet", "metrics/", "trajectories/", "checkpoint_"):
        assert any(part in f for f in files), (part, files)
    ours = [f for f in files if not f.startswith("tune/")]  # Tune keeps hidden markers of its own
    assert not any(f.endswith(".tmp") or "/." in f or f.startswith(".") for f in ours), ours
    # fetch to a local folder, and report from it
    fetched = _uavbs(env, "fetch", "ons3", "--storage", storage, "--to", str(tmp_path / "local"))
    assert fetched.returncode == 0, fetched.stderr[-3000:]
    m = pd.read_parquet(tmp_path / "local" / "ons3" / "metrics")
    assert sorted(m.iteration) == list(range(1, 9))
    trials = pd.read_parquet(tmp_path / "local" / "ons3" / "trials.parquet")
    assert trials.status.tolist() == ["TERMINATED"]
    report = _uavbs(
        env,
        "report",
        str(tmp_path / "local" / "ons3"),
        "--out",
        str(tmp_path / "rep"),
        "--oracle-draws",
        "1",
        "--reference-episodes",
        "1",
    )
    assert report.returncode == 0, report.stderr[-3000:]
    assert (tmp_path / "rep").is_dir() and any((tmp_path / "rep").iterdir())


def test_a_table_whose_writer_fails_midway_leaves_the_old_object(s3, monkeypatch):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from uavbs.system import results

    fs, _ = s3
    path = f"{BUCKET}/atomic/table.parquet"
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
