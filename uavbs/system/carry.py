"""`uavbs carry`: a stopped experiment's state, small enough to commit, for a run that cannot
finish on the machine that started it.

`carry_experiment(storage, experiment, to)` writes `<to>/<experiment>/`, a storage folder that
`uavbs train` continues once it is copied out of the repository:

    cp -r <to>/<experiment> <storage2>/
    uavbs train <storage2>/<experiment>/config.yaml --storage <storage2> --resume

(its `config.yaml` is the resolved config the run started with, `--set` overrides included, so
it resumes as the original command with `--resume` does).

It holds:
    config.yaml, trials.parquet             as in storage
    metrics/<trial>-000001-<it>.parquet     every row up to the checkpoint the trial continues
                                            from (iteration `it`), in one file per trial
    trajectories/<trial>-<it>.parquet       the evaluations up to it
    tune/                                   Tune's newest experiment state, its searcher state
                                            and `tuner.pkl`; per trial its params and the one
                                            checkpoint folder that state resumes from

Tune's per-iteration logs (result.json, progress.csv, event files) and the older checkpoints stay
behind: a resume reads neither. At the paper's settings a trial carries 2.3 MB of checkpoint,
0.35 KB of metrics per iteration and 63 KB per evaluation (one per 200 iterations). Everything
is read before anything is written; the folder is built under a temporary name and then takes
the place of an earlier carry of the experiment.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import NamedTuple

import pyarrow.fs as pafs
import pyarrow.parquet as pq

from uavbs.system.checkpoint import CHECKPOINT_FILE, CheckpointError, load_stored_checkpoint
from uavbs.system.results import (
    CONFIG,
    EVAL_FILE,
    METRICS,
    TRAJECTORIES,
    TRIALS,
    TUNE_DIR,
    ResultsError,
    filesystem,
    list_dir,
    read_bytes,
    read_trial_metrics,
)

# Tune's files of the experiment (the newest of each timestamped kind is carried)
EXPERIMENT_STATE, SEARCHER_STATE, TUNER = "experiment_state-", "basic-variant-state-", "tuner.pkl"
TRIAL_PARAMS = ("params.json", "params.pkl")


class CarriedTrial(NamedTuple):
    trial_id: str
    iteration: int  # the checkpoint's: the resumed trial continues after it
    checkpoint: str  # Tune's checkpoint folder, e.g. checkpoint_000117


class Carried(NamedTuple):
    folder: Path
    trials: list[CarriedTrial]
    size_bytes: int


def carry_experiment(storage: str, experiment: str, to: str) -> Carried:
    """Write the resumable state of `experiment` in `storage` into `<to>/<experiment>/` (see the
    module's docstring); refuses, before writing anything, a folder that is not an experiment of
    `uavbs train` or whose trials have no checkpoint yet."""
    fs, root = filesystem(storage)
    src = f"{root}/{experiment}"
    dst = Path(to).absolute() / experiment
    _check_destination(dst, src, fs)
    files, trials = _experiment_files(fs, src)
    tables = {}
    evaluations = list_dir(fs, f"{src}/{TRAJECTORIES}")
    for t in trials:
        files |= _trial_files(fs, src, t, evaluations)
        metrics = f"{METRICS}/{t.trial_id}-000001-{t.iteration:06d}.parquet"
        tables[metrics] = read_trial_metrics(fs, src, t.trial_id, t.iteration)
    dst.parent.mkdir(parents=True, exist_ok=True)
    build = Path(tempfile.mkdtemp(prefix=f".{experiment}.carry-", dir=dst.parent))
    try:
        for rel, data in {**files, **tables}.items():
            (build / rel).parent.mkdir(parents=True, exist_ok=True)
            if isinstance(data, bytes):
                (build / rel).write_bytes(data)
            else:
                pq.write_table(data, build / rel)
        _replace(build, dst)
    except BaseException:
        shutil.rmtree(build, ignore_errors=True)
        raise
    size = sum(p.stat().st_size for p in dst.rglob("*") if p.is_file())
    return Carried(dst, trials, size)


def _check_destination(dst: Path, src: str, fs: pafs.FileSystem) -> None:
    """`dst` may only be new or an earlier carry (an export or the storage itself is refused)."""
    if isinstance(fs, pafs.LocalFileSystem) and Path(src).absolute() == dst:
        raise ResultsError(f"{dst}: that is the experiment's own storage; carry it elsewhere")
    if dst.exists() and not (dst / TUNE_DIR).is_dir():
        raise ResultsError(
            f"{dst}: holds something other than a carry of the experiment (an export?); "
            "carry into another folder (nothing was written)"
        )


def _experiment_files(fs: pafs.FileSystem, src: str) -> tuple[dict[str, bytes], list[CarriedTrial]]:
    """({path in the carry: contents} of the experiment's own files, the trials to carry)."""
    tune_src = f"{src}/{TUNE_DIR}"
    names = [i.base_name for i in list_dir(fs, tune_src)]
    for needed in (CONFIG, TRIALS):
        if fs.get_file_info(f"{src}/{needed}").type != pafs.FileType.File:
            raise ResultsError(f"{src}: no {needed}: not an experiment folder of uavbs train")
    state = newest_state(names)
    if state is None or TUNER not in names:
        raise ResultsError(f"{tune_src}: no Tune experiment state to resume from")
    files = {name: read_bytes(fs, f"{src}/{name}") for name in (CONFIG, TRIALS)}
    searcher = sorted(n for n in names if n.startswith(SEARCHER_STATE))
    for name in (state, TUNER, *searcher[-1:]):
        files[f"{TUNE_DIR}/{name}"] = read_bytes(fs, f"{tune_src}/{name}")
    trials = resumed_checkpoints(json.loads(files[f"{TUNE_DIR}/{state}"]), fs, tune_src)
    if not trials:
        raise ResultsError(f"{tune_src}: no trial has a checkpoint yet: nothing to carry")
    return files, trials


def _trial_files(
    fs: pafs.FileSystem, src: str, t: CarriedTrial, evaluations: list[pafs.FileInfo]
) -> dict[str, bytes]:
    """A trial's Tune params, its resumed checkpoint and its evaluations (of the experiment's
    `evaluations`) up to it."""
    trial_dir = f"{src}/{TUNE_DIR}/{t.trial_id}"
    files = {}
    for info in list_dir(fs, trial_dir):
        if info.base_name in TRIAL_PARAMS:
            files[f"{TUNE_DIR}/{t.trial_id}/{info.base_name}"] = read_bytes(fs, info.path)
    for info in list_dir(fs, f"{trial_dir}/{t.checkpoint}"):
        files[f"{TUNE_DIR}/{t.trial_id}/{t.checkpoint}/{info.base_name}"] = read_bytes(
            fs, info.path
        )
    for info in evaluations:
        m = EVAL_FILE.match(info.base_name)
        if m and m["trial"] == t.trial_id and int(m["first"]) <= t.iteration:
            files[f"{TRAJECTORIES}/{info.base_name}"] = read_bytes(fs, info.path)
    return files


def newest_state(names: list[str]) -> str | None:
    """The experiment state Tune restores: the newest `experiment_state-<time>.json`."""
    states = sorted(n for n in names if n.startswith(EXPERIMENT_STATE) and n.endswith(".json"))
    return states[-1] if states else None


def check_resumable(storage: str, experiment: str) -> None:
    """Every checkpoint a `--resume` of `experiment` continues from reads as a uavbs checkpoint:
    a truncated, foreign or missing file is one `CheckpointError` naming it before any trial
    starts (not a trial that fails, is retried and fails again)."""
    fs, root = filesystem(storage)
    tune_src = f"{root}/{experiment}/{TUNE_DIR}"
    state = newest_state([i.base_name for i in list_dir(fs, tune_src)])
    if state is None:
        return  # Tune starts the grid afresh
    trials = resumed_checkpoints(json.loads(read_bytes(fs, f"{tune_src}/{state}")), fs, tune_src)
    for t in trials:
        path = f"{tune_src}/{t.trial_id}/{t.checkpoint}/checkpoint_{t.iteration:06d}.pt"
        try:
            load_stored_checkpoint(fs, path)
        except CheckpointError as err:
            raise CheckpointError(
                f"{err}; --resume continues from it (nothing was changed)"
            ) from None


def resumed_checkpoints(state: dict, fs: pafs.FileSystem, tune_src: str) -> list[CarriedTrial]:
    """Each trial of Tune's experiment `state` with the checkpoint a restore of it resumes from
    (Tune's latest checkpoint of the trial, which may be older than the newest folder when the
    state was written before it); trials without one are left out."""
    from ray.tune.experiment.trial import Trial  # Tune's own reading of its state

    out = []
    for trial_json, run_metadata in state.get("trial_data", []):
        trial = Trial.from_json_state(trial_json, stub=True)
        trial.restore_run_metadata(run_metadata)
        if trial.checkpoint is None:
            continue
        tid = trial.config["trial"]["trial_id"]
        folder = Path(trial.checkpoint.path).name
        found = [
            m
            for i in list_dir(fs, f"{tune_src}/{tid}/{folder}")
            if (m := CHECKPOINT_FILE.match(i.base_name))
        ]
        if len(found) != 1:
            raise ResultsError(
                f"{tune_src}/{tid}/{folder}: Tune resumes trial {tid} from this checkpoint, "
                "but it holds no uavbs checkpoint file"
            )
        out.append(CarriedTrial(tid, int(found[0][1]), folder))
    return out


def _replace(build: Path, dst: Path) -> None:
    """`build` takes the place of `dst` (an earlier carry, removed only after the swap)."""
    old = None
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old-{build.name}")
        dst.rename(old)
    build.rename(dst)
    if old is not None:
        shutil.rmtree(old)
