"""Experiment results as parquet, on a local folder or any pyarrow filesystem URI.

Layout under `<storage>/<experiment>/`:
    metrics/<trial>-<first>-<last>.parquet   one row per (trial, iteration)
    trajectories/<trial>-<iteration>.parquet evaluation episodes, one row per step
    trials.parquet                           one row per trial: config, status, final metrics
    config.yaml                              the resolved experiment config
    tune/                                    Ray Tune's own state (restore, checkpoints)

Every file is written under a hidden temporary name (readers skip names starting with
'.') and renamed, so `pandas.read_parquet(<dir>/metrics)` never sees a half file, even of
a running or crashed experiment. On an object store a PUT is already atomic.
Metric files are flushed exactly at checkpoints, before the checkpoint is written; a
trial resumed from checkpoint k deletes any later file, so no row is ever duplicated.
"""

from __future__ import annotations

import contextlib
import os
import re
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq


class ResultsError(Exception):
    """Stored results that cannot serve the request (the CLI prints it, without a traceback)."""


METRICS, TRAJECTORIES, TRIALS, CONFIG = "metrics", "trajectories", "trials.parquet", "config.yaml"
TUNE_DIR = "tune"  # Tune's state: a folder per trial, in it checkpoint_<n>/ folders
TUNE_CHECKPOINT = re.compile(r"checkpoint_(\d{6})")  # a Tune checkpoint folder's name
METRIC_FILE = re.compile(r"^(?P<trial>.+)-(?P<first>\d{6})-(?P<last>\d{6})\.parquet$")
EVAL_FILE = re.compile(
    r"^(?P<trial>.+)-(?P<first>\d{6})\.parquet$"
)  # `first`: the evaluation's iteration


def is_uri(storage: str) -> bool:
    """A pyarrow filesystem URI (`s3://…`, `file://…`) rather than a local folder."""
    return "://" in storage


def resolve_storage(storage: str) -> str:
    """The storage as another process sees it: a URI as is, a local folder made absolute."""
    return storage if is_uri(storage) else os.path.abspath(storage)


# What pyarrow's S3 filesystem reads from the environment: credentials, region and endpoint
S3_ENVIRONMENT = (
    "AWS_ACCESS_KEY_ID",
    "AWS_SECRET_ACCESS_KEY",
    "AWS_SESSION_TOKEN",
    "AWS_DEFAULT_REGION",
    "AWS_REGION",
    "AWS_ENDPOINT_URL",
    "AWS_ENDPOINT_URL_S3",
    "AWS_PROFILE",
)


def storage_environment(storage: str, environ: dict[str, str]) -> dict[str, str]:
    """The variables of `environ` that another process needs to reach `storage`: the S3 ones
    for an `s3://` URI, none otherwise."""
    if not storage.startswith("s3://"):
        return {}
    return {k: environ[k] for k in S3_ENVIRONMENT if k in environ}


def filesystem(storage: str) -> tuple[pafs.FileSystem, str]:
    """(filesystem, root path) for a local folder or a URI such as `s3://bucket/prefix`."""
    if is_uri(storage):
        return pafs.FileSystem.from_uri(storage)
    return pafs.LocalFileSystem(), os.path.abspath(storage)


def _is_local(fs: pafs.FileSystem) -> bool:
    return isinstance(fs, pafs.LocalFileSystem)


def write_atomic(fs: pafs.FileSystem, path: str, data: pa.Table | bytes) -> None:
    """Write `data` (a table as parquet, or raw bytes) to `path`, so that a reader sees the old
    file or the whole new one. Locally via a hidden temporary name and a rename; on an object
    store (no rename) the file is made in memory first and then uploaded in one request, and an
    object appears only when its upload completes."""
    parent, name = path.rsplit("/", 1)
    fs.create_dir(parent, recursive=True)
    if _is_local(fs):
        tmp = f"{parent}/.{name}.{uuid.uuid4().hex[:8]}.tmp"
        if isinstance(data, pa.Table):
            pq.write_table(data, tmp, filesystem=fs)
        else:
            with fs.open_output_stream(tmp) as f:
                f.write(data)
        fs.move(tmp, path)
        return
    if isinstance(data, pa.Table):
        sink = pa.BufferOutputStream()
        pq.write_table(data, sink)
        data = sink.getvalue().to_pybytes()
    with fs.open_output_stream(path) as f:
        f.write(data)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A hidden temporary path beside local `path` to write to; renamed onto `path` when the block
    ends, removed if it raises (so `path` is old or whole, never half). The temporary name keeps
    the suffix, so writers that infer the format from it (matplotlib) still do."""
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.stem}.{uuid.uuid4().hex[:8]}.tmp{final.suffix}")
    try:
        yield tmp
        os.replace(tmp, final)
    finally:
        tmp.unlink(missing_ok=True)


def rows_to_table(rows: list[dict[str, Any]]) -> pa.Table:
    """Rows as a table with every key any row has (null where a row lacks it); pyarrow alone
    takes the first row's keys and drops the others'."""
    keys = list(dict.fromkeys(k for row in rows for k in row))
    return pa.Table.from_pylist([{k: row.get(k) for k in keys} for row in rows])


class TrialWriter:
    """Buffers one trial's metric rows and evaluation batches; flushes them atomically."""

    def __init__(self, storage: str, experiment: str, trial_id: str, columns: dict[str, Any]):
        self.fs, root = filesystem(storage)
        self.dir = f"{root}/{experiment}"
        self.trial_id = trial_id
        self.columns = columns  # grid keys, trial id and config facts added to every row
        self.rows: list[dict[str, Any]] = []
        self.evals: list[tuple[int, pa.RecordBatch]] = []

    def add_row(self, row: dict[str, Any]) -> None:
        self.rows.append({**self.columns, **row})

    def add_eval(self, iteration: int, batch: pa.RecordBatch) -> None:
        self.evals.append((iteration, batch))

    def flush(self) -> None:
        if self.rows:
            first, last = self.rows[0]["iteration"], self.rows[-1]["iteration"]
            path = f"{self.dir}/{METRICS}/{self.trial_id}-{first:06d}-{last:06d}.parquet"
            write_atomic(self.fs, path, rows_to_table(self.rows))
            self.rows = []
        for it, batch in self.evals:
            table = pa.Table.from_batches([batch])
            for name, value in reversed(list(self.columns.items())):
                table = table.add_column(0, name, pa.array([value] * table.num_rows))
            table = table.add_column(0, "iteration", pa.array([it] * table.num_rows, pa.int32()))
            write_atomic(
                self.fs, f"{self.dir}/{TRAJECTORIES}/{self.trial_id}-{it:06d}.parquet", table
            )
        self.evals = []

    def truncate_after(self, iteration: int) -> None:
        """Delete this trial's files beyond `iteration` (a resume from that checkpoint)."""
        for sub, pattern in ((METRICS, METRIC_FILE), (TRAJECTORIES, EVAL_FILE)):
            for info in list_dir(self.fs, f"{self.dir}/{sub}"):
                m = pattern.match(info.base_name)
                if m and m["trial"] == self.trial_id and int(m["first"]) > iteration:
                    self.fs.delete_file(info.path)

    def clear(self) -> None:
        """Delete all of this trial's files (a restart from scratch)."""
        self.truncate_after(0)


def write_trials(storage: str, experiment: str, trials: dict[str, dict[str, Any]]) -> None:
    """The trials table (one record per trial id, without its grid `columns`), atomically."""
    fs, root = filesystem(storage)
    rows = [
        {"trial_id": tid, **{k: v for k, v in rec.items() if k != "columns"}}
        for tid, rec in trials.items()
    ]
    write_atomic(fs, f"{root}/{experiment}/{TRIALS}", rows_to_table(rows))


def read_trials(storage: str, experiment: str) -> list[dict[str, Any]]:
    """The trials table's records; none if the experiment has not written one yet."""
    fs, root = filesystem(storage)
    path = f"{root}/{experiment}/{TRIALS}"
    if fs.get_file_info(path).type == pa.fs.FileType.NotFound:
        return []
    return pq.read_table(path, filesystem=fs).to_pylist()


def read_bytes(fs: pafs.FileSystem, path: str) -> bytes:
    with fs.open_input_stream(path) as f:
        return f.read()


def read_trial_metrics(
    fs: pafs.FileSystem, exp_dir: str, trial_id: str, until: int | None = None
) -> pa.Table:
    """A trial's metric rows in iteration order, checked to be iterations 1…N once each: N is
    `until` (the rows after it are left out, as a resume from its checkpoint drops them) or as
    many as there are."""
    import pyarrow.compute as pc
    import pyarrow.dataset as ds

    files = sorted(
        i.path
        for i in list_dir(fs, f"{exp_dir}/{METRICS}")
        if (m := METRIC_FILE.match(i.base_name))
        and m["trial"] == trial_id
        and (until is None or int(m["first"]) <= until)
    )
    if not files:
        raise ResultsError(f"{exp_dir}/{METRICS}: no metrics of trial {trial_id}")
    table = ds.dataset(files, filesystem=fs, format="parquet").to_table()
    if until is not None:
        table = table.filter(pc.field("iteration") <= until)
    table = table.sort_by("iteration")
    n = table.num_rows if until is None else until
    if table["iteration"].to_pylist() != list(range(1, n + 1)):
        raise ResultsError(
            f"{exp_dir}/{METRICS}: trial {trial_id}'s rows are not iterations 1…{n} once each"
        )
    return table


def list_dir(fs: pafs.FileSystem, path: str) -> list[pafs.FileInfo]:
    info = fs.get_file_info(path)
    if info.type != pafs.FileType.Directory:
        return []
    return fs.get_file_info(pafs.FileSelector(path, recursive=False))


def read_table(storage: str, experiment: str, what: str) -> pa.Table:
    """The whole `metrics` / `trajectories` table (or `trials.parquet`) of an experiment."""
    import pyarrow.dataset as ds

    fs, root = filesystem(storage)
    path = f"{root}/{experiment}/{what}"
    if fs.get_file_info(path).type == pafs.FileType.NotFound:
        return pa.table({})
    files = ds.dataset(path, filesystem=fs, format="parquet")
    # every file's columns (a dataset takes the first file's schema and drops what others add:
    # rows written by a newer uavbs beside older ones, e.g. pooled exports)
    schema = pa.unify_schemas(
        [f.physical_schema for f in files.get_fragments()], promote_options="permissive"
    )
    return ds.dataset(path, schema=schema, filesystem=fs, format="parquet").to_table()


def fetch_experiment(storage: str, experiment: str, to: str) -> int:
    """Copy the experiment's finished files (not Tune's state) to `<to>/<experiment>`.

    Works on a running experiment: only complete files exist under visible names, and
    each lands locally under a temporary name first. Returns the number of files copied.
    """
    fs, root = filesystem(storage)
    src = f"{root}/{experiment}"
    if fs.get_file_info(src).type != pafs.FileType.Directory:
        raise FileNotFoundError(f"{src}: no experiment '{experiment}' in storage {storage}")
    local = pafs.LocalFileSystem()
    dst = os.path.abspath(os.path.join(to, experiment))
    count = 0
    for info in fs.get_file_info(pafs.FileSelector(src, recursive=True)):
        rel = info.path[len(src) + 1 :]
        if (
            info.type != pafs.FileType.File
            or rel.startswith(f"{TUNE_DIR}/")
            or any(part.startswith(".") for part in rel.split("/"))
        ):
            continue
        write_atomic(local, f"{dst}/{rel}", read_bytes(fs, info.path))
        count += 1
    return count
