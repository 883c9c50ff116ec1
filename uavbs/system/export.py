"""`uavbs export`: the finished trials of an experiment in a compact form meant to be committed.

Under `<to>/<experiment>/`, in the storage layout, so that `uavbs report` and `uavbs evaluate`
read an export folder as they read a storage folder:
    config.yaml                            the experiment's resolved config
    trials.parquet                         one row per exported trial (its config, status, times)
    metrics/<trial>-000001-<last>.parquet  every iteration's row: the non-float columns and the
                                           float columns of `KEPT_FLOATS`, in float32
    trajectories/<trial>-<last>.parquet    the final evaluation's episodes
    policies/<trial>.pt                    the final policy (`checkpoint.save_policy`)

Exports of one experiment from several machines (e.g. each run with its own
`--set grid.seed=[…]`) pool into one folder; a trial exported twice (the same grid values, even
under another grid index) is kept once, from the export holding most of its iterations. Only
trials that ran all their iterations (TERMINATED) are exported. Every file is written under a
temporary name and renamed.

`--as CONFIG` exports them as grid points of another experiment instead: each trial whose
validated trial config equals one of CONFIG's grid points (the same computation, e.g.
`reward.yaml`'s r1 trials and `radio.yaml`'s high-rise ones) goes in under that experiment's name
and that point's trial id and grid values, its record naming where it came from (`exported_from`).
The source may be an export folder itself (`--storage runs`): its policies stand in for the
final checkpoints.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, NamedTuple

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.fs as pafs
import pyarrow.parquet as pq
import yaml

from uavbs.config import (
    ExperimentConfig,
    TrialConfig,
    differences,
    expand_grid,
    load_experiment,
)
from uavbs.system.checkpoint import (
    CHECKPOINT_FILE,
    load_policy,
    load_stored_checkpoint,
    save_policy,
)
from uavbs.system.results import (
    CONFIG,
    METRICS,
    TRAJECTORIES,
    TRIALS,
    TUNE_CHECKPOINT,
    TUNE_DIR,
    ResultsError,
    filesystem,
    read_bytes,
    read_trial_metrics,
    read_trials,
    write_atomic,
    write_trials,
)
from uavbs.system.schema import TELEMETRY

POLICIES = "policies"
# The float metric columns kept: every batch mean of the env's telemetry but the cluster centre (the
# report, its claims and figures read them) and the learning diagnostics a reader looks at first.
# The non-float columns (ids, grid keys, counts, flags) are all kept.
KEPT_FLOATS = (
    "reward",
    *(name for name in TELEMETRY if name not in ("cluster_x", "cluster_y")),
    "episode_return",
    "episodes",
    "trpo_kl",
    "trpo_entropy",
    "trpo_policy_std",
    "trpo_explained_variance",
    "trpo_value_loss_after",
    "trpo_aux_loss_before",
    "trpo_aux_loss_after",
    "trpo_aux_label_var",
    "trpo_aux_kl",
    "trpo_aux_posterior_nll",
    "time_iteration",
)
_INDEX = re.compile(r"^t\d+_")


def trial_key(trial_id: str) -> str:
    """A trial's identity within its experiment: its grid values, without the grid index (which
    depends on how much of the grid a run was given: `t002_seed=1_reward=r1` → `seed=1_reward=r1`)."""
    return _INDEX.sub("", trial_id)


def compact_metrics(table: pa.Table) -> pa.Table:
    """`table` with the float columns outside `KEPT_FLOATS` dropped and the others as float32."""
    keep = [
        f.name for f in table.schema if not pa.types.is_floating(f.type) or f.name in KEPT_FLOATS
    ]
    table = table.select(keep)
    for i, f in enumerate(table.schema):
        if pa.types.is_floating(f.type):
            table = table.set_column(i, f.name, pc.cast(table[f.name], pa.float32()))
    return table


class Exported(NamedTuple):
    folder: Path  # the export folder written: <to>/<experiment name>
    trials: list[str]  # the exported trial ids (the grid points' ids with `as_config`)


def export_experiment(
    storage: str, experiment: str, to: str, as_config: str | None = None
) -> Exported:
    """Export every TERMINATED trial of `experiment` in `storage` into `<to>/<experiment>/` (with
    `as_config`, those that are grid points of that experiment file, into its folder). Refuses
    (before writing anything) an experiment with no finished trial, and a folder holding an
    export of the same name under another config."""
    fs, root = filesystem(storage)
    src = f"{root}/{experiment}"
    records = {r["trial_id"]: r for r in read_trials(storage, experiment)}
    if not records:
        raise ResultsError(f"{src}: no {TRIALS}: not an experiment folder of uavbs train")
    done = [tid for tid, r in records.items() if r.get("status") == "TERMINATED"]
    if not done:
        raise ResultsError(f"{src}: no trial has finished all its iterations (TERMINATED) yet")
    config_text = read_bytes(fs, f"{src}/{CONFIG}").decode()
    name, renamed, old_grid = experiment, {tid: (tid, {}) for tid in done}, []
    if as_config is not None:
        old_grid = list(yaml.safe_load(config_text).get("grid") or {})
        target = load_experiment(as_config)
        name, config_text = (
            target.name,
            yaml.safe_dump(target.model_dump(mode="json"), sort_keys=False),
        )
        renamed = _as_grid_points(records, done, target, as_config, src)
    dst = Path(to).absolute() / name
    if (dst / TUNE_DIR).is_dir():
        raise ResultsError(
            f"{dst}: a storage folder or a carry (it has {TUNE_DIR}/), not an export folder; "
            "export into another folder (nothing was written)"
        )
    _check_same_experiment(dst / CONFIG, config_text)
    # read everything first: a missing file refuses the export before anything is written
    found = {}
    for tid, (new, point) in renamed.items():
        metrics, final_eval, state = _read_trial(fs, src, tid)
        record = records[tid]
        if as_config is not None:
            metrics, final_eval = (_regrid(t, new, old_grid, point) for t in (metrics, final_eval))
            record = {k: v for k, v in record.items() if k not in old_grid} | point
            record |= {"trial_id": new, "exported_from": f"{experiment}/{tid}"}
        found[new] = (metrics, final_eval, state, record)
    _write_export(dst, name, config_text, found)
    return Exported(dst, list(found))


def _as_grid_points(
    records: dict[str, dict], done: list[str], target: ExperimentConfig, source: str, src: str
) -> dict[str, tuple[str, dict[str, Any]]]:
    """{trial id: (the grid point's trial id in `target`, its grid values)} for every finished
    trial whose validated trial config is one of `target`'s grid points."""
    from uavbs.system.experiment import trial_id  # Tune's module: only when needed

    points = {
        cfg.model_dump_json(): (trial_id(i, point), point)
        for i, (point, cfg) in enumerate(expand_grid(target, source))
    }
    renamed = {}
    for tid in done:
        ours = TrialConfig.model_validate_json(records[tid]["config"]).model_dump_json()
        if ours in points:
            renamed[tid] = points[ours]
    if not renamed:
        raise ResultsError(
            f"{source}: no grid point has the trial config of a finished trial of {src} "
            "(nothing was written)"
        )
    return renamed


def _regrid(table: pa.Table | None, tid: str, old_grid: list[str], point: dict) -> pa.Table | None:
    """`table` under trial id `tid`, its old grid columns replaced by `point`'s values."""
    if table is None:
        return None
    ids = pa.array([tid] * len(table)).cast(table.schema.field("trial_id").type)
    table = table.set_column(table.column_names.index("trial_id"), "trial_id", ids)
    table = table.drop_columns([c for c in {*old_grid, *point} if c in table.column_names])
    for key, value in point.items():
        table = table.append_column(key, pa.array([value] * len(table)))
    return table


def _write_export(dst: Path, experiment: str, config_text: str, found: dict[str, tuple]) -> None:
    """Write the trials `found` ({trial id: (metrics, final evaluation, checkpoint, record)})
    into the export folder `dst`, each replacing a shorter export of itself."""
    local = pafs.LocalFileSystem()
    previous = {r["trial_id"]: r for r in read_trials(str(dst.parent), experiment)}
    if not (dst / CONFIG).is_file():
        write_atomic(local, str(dst / CONFIG), config_text.encode())
    for tid, (metrics, final_eval, state, record) in found.items():
        last = int(metrics["iteration"][-1].as_py())
        for old in [t for t in previous if trial_key(t) == trial_key(tid)]:
            old_last = int(previous[old].get("iteration") or 0)
            if old != tid and old_last > last:
                break  # a longer export of the same trial is already there
            _remove(dst, old)
            del previous[old]
        else:
            write_atomic(local, f"{dst}/{METRICS}/{tid}-000001-{last:06d}.parquet", metrics)
            if final_eval is not None:
                write_atomic(local, f"{dst}/{TRAJECTORIES}/{tid}-{last:06d}.parquet", final_eval)
            save_policy(dst / POLICIES / f"{tid}.pt", state)
            previous[tid] = {k: v for k, v in record.items() if k != "trial_id"}
    write_trials(str(dst.parent), experiment, previous)


def _check_same_experiment(path: Path, config_text: str) -> None:
    """An export folder holds one experiment: the same config but for its grid (each machine may
    run other seeds) and its scheduling fields."""
    if not path.is_file():
        return
    loose = ("grid", "max_concurrent_trials", "trial_retries")
    # compared as validated configs, as `--resume` does: a field a newer uavbs added, at its
    # default, is the same experiment
    ours, theirs = (
        json.loads(ExperimentConfig.model_validate(yaml.safe_load(text)).model_dump_json())
        for text in (config_text, path.read_text())
    )
    changed = differences(
        {k: v for k, v in theirs.items() if k not in loose},
        {k: v for k, v in ours.items() if k not in loose},
    )
    if changed:
        raise ResultsError(
            f"{path}: the trials there ran another config (it differs in {', '.join(changed)}); "
            "export into another folder (nothing was written)"
        )


def _read_trial(fs: pafs.FileSystem, src: str, tid: str) -> tuple[pa.Table, pa.Table | None, dict]:
    """(compact metrics in iteration order, the final evaluation or None, the final checkpoint)."""
    table = compact_metrics(read_trial_metrics(fs, src, tid))
    last = table["iteration"][-1].as_py()
    eval_path = f"{src}/{TRAJECTORIES}/{tid}-{last:06d}.parquet"
    final_eval = (
        pq.read_table(eval_path, filesystem=fs)
        if fs.get_file_info(eval_path).type == pafs.FileType.File
        else None
    )
    return table, final_eval, _final_checkpoint(fs, src, tid, last)


def _final_checkpoint(fs: pafs.FileSystem, src: str, tid: str, last: int) -> dict[str, Any]:
    """The trial's checkpoint of iteration `last`, from Tune's folder in storage, or its policy
    when `src` is itself an export folder (re-exported, e.g. `--as` another experiment)."""
    trial_dir = f"{src}/{TUNE_DIR}/{tid}"
    for info in fs.get_file_info(
        pafs.FileSelector(trial_dir, allow_not_found=True, recursive=True)
    ):
        m = CHECKPOINT_FILE.match(info.base_name)
        parent = info.path.rsplit("/", 2)[-2]
        if m and int(m[1]) == last and TUNE_CHECKPOINT.fullmatch(parent):
            return _final(load_stored_checkpoint(fs, info.path), info.path, last)
    exported = f"{src}/{POLICIES}/{tid}.pt"
    if fs.get_file_info(exported).type == pafs.FileType.File:
        return _final(load_stored_checkpoint(fs, exported, load_policy), exported, last)
    raise ResultsError(f"{trial_dir}: no checkpoint of the final iteration {last} (nor {exported})")


def _final(state: dict[str, Any], path: str, last: int) -> dict[str, Any]:
    """`state`, checked to be of its trial's final iteration `last`."""
    if state["iteration"] != last or json.loads(state["config"])["trpo"]["iterations"] != last:
        raise ResultsError(f"{path}: not the trial's final checkpoint")
    return state


def _remove(dst: Path, tid: str) -> None:
    """An exported trial's files (it is replaced by a longer or newer export of itself)."""
    for path in (
        *(dst / METRICS).glob(f"{tid}-*.parquet"),
        *(dst / TRAJECTORIES).glob(f"{tid}-*.parquet"),
        dst / POLICIES / f"{tid}.pt",
    ):
        path.unlink(missing_ok=True)
