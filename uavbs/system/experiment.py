"""Experiment grids on Ray Tune: one Tune trial per (config, seed) grid point.

Tune provides what a scheduler must not get wrong: a placement group per trial (so the
trial's learner and workers are reserved together), retries that resume from the trial's
last checkpoint (`FailureConfig`), and experiment restore (`--resume`: finished trials
are not rerun, unfinished ones continue from their checkpoints). Hand-written: the grid's
trial records and resources (here), the trainable (`trainable.py`), the progress log and the
`trials` table (`progress.py`) and the parquet results (`results.py`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
from collections.abc import Iterator
from typing import Any

import pyarrow as pa
import ray
import yaml
from pydantic import ValidationError
from ray import tune
from ray.tune.logger import CSVLoggerCallback, JsonLoggerCallback

from uavbs.config import (
    DRIVER_CPUS,
    ConfigError,
    ExperimentConfig,
    TrialConfig,
    differences,
    expand_grid,
)
from uavbs.learn.precision import auto_note, uses_auto
from uavbs.system.carry import check_resumable
from uavbs.system.progress import GridOrder, ProgressLog
from uavbs.system.results import (
    CONFIG,
    TUNE_DIR,
    filesystem,
    read_bytes,
    read_trials,
    resolve_storage,
    write_atomic,
    write_trials,
)
from uavbs.system.trainable import REPORTED, run_trial


def trial_id(index: int, point: dict[str, Any]) -> str:
    """Stable, readable id: the grid index and its values (`t003_radio=suburban_seed=2`)."""
    parts = [f"{k.split('.')[-1]}={v}" for k, v in point.items()]
    text = "_".join([f"t{index:03d}", *parts])
    return re.sub(r"[^A-Za-z0-9_.=-]", "-", text)[:120]


def grid_values(points: list[tuple[dict[str, Any], TrialConfig]]) -> list[dict[str, Any]]:
    """Every trial's grid-key values as columns: the validated value (tuples as lists) when all of
    a key's values share a type, else its canonical text (a string as is, anything else as JSON), so
    that one key is one
    column type in parquet (e.g. `env.start: [random, [0, 0, 100]]` becomes text)."""
    dumped = [json.loads(cfg.model_dump_json()) for _, cfg in points]
    out: list[dict[str, Any]] = [{} for _ in points]
    for key in points[0][0] if points else {}:
        values = []
        for d in dumped:
            node: Any = d
            for part in key.split("."):
                node = node[part]
            values.append(node)
        uniform = len({_type_of(v) for v in values}) == 1
        for row, v in zip(out, values, strict=True):
            row[key] = v if uniform else v if isinstance(v, str) else json.dumps(v)
    return out


def _type_of(value: Any) -> tuple:
    """A value's type, and for a list its elements' types (lists of ints and of floats differ)."""
    if isinstance(value, list):
        return (list, *sorted({type(v).__name__ for v in value}))
    return (type(value),)


def trial_columns(tid: str, cfg: TrialConfig, grid: dict[str, Any]) -> dict[str, Any]:
    """Columns added to every row: trial id, the main config facts, every grid key."""
    return {
        "trial_id": tid,
        "seed": cfg.seed,
        "radio": cfg.env.radio,
        "reward_fn": cfg.env.reward,
        **grid,
    }


def trial_records(
    exp: ExperimentConfig, points: list, storage: str, previous: dict[str, dict[str, Any]]
) -> tuple[dict[str, dict[str, Any]], list[dict[str, Any]]]:
    """(the trials table's records by trial id, the Tune grid's trial configs)."""
    trials: dict[str, dict[str, Any]] = {}
    configs = []
    for i, ((point, cfg), grid) in enumerate(zip(points, grid_values(points), strict=True)):
        tid = trial_id(i, point)
        cols = trial_columns(tid, cfg, grid)
        trials[tid] = {
            **{k: v for k, v in cols.items() if k != "trial_id"},
            "status": "PENDING",
            "retries": 0,  # failures Tune retried from the trial's last checkpoint
            "last_failure": "",
            "config": cfg.model_dump_json(),
        }
        trials[tid].update({k: v for k, v in previous.get(tid, {}).items() if k != "trial_id"})
        configs.append(
            {
                "trial_id": tid,
                "trial_json": cfg.model_dump_json(),
                "columns": cols,
                "experiment": exp.name,
            }
        )
    return trials, configs


def _dirname(trial: Any) -> str:
    return trial.config["trial"]["trial_id"]


def _resources(cfg: TrialConfig) -> tune.PlacementGroupFactory:
    """Bundle 0 runs the trial driver (Tune's trainable), bundle 1 the learner, then one per worker;
    in all `learner_cpus + num_workers·worker_cpus` CPUs (1 by default)."""
    r = cfg.rollout
    bundles = [{"CPU": DRIVER_CPUS}, {"CPU": r.learner_actor_cpus}] + [
        {"CPU": r.worker_cpus}
    ] * max(1, r.num_workers)
    return tune.PlacementGroupFactory(bundles)


# A trial that ends well hands its process (Tune's trainable) to the next trial of the same
# resources: a Python that has imported Ray, Tune and torch already, ~3 s of a CPU per trial.
# Its learner and workers are new actors all the same, so no state passes between trials.
REUSE_TRIAL_PROCESSES = True


def run_experiment(
    exp: ExperimentConfig, source: str, storage: str, resume: bool = False
) -> dict[str, dict]:
    """Run (or `resume`) every trial of `exp`; results under `<storage>/<exp.name>/`."""
    storage = resolve_storage(storage)  # as the trials see it: Tune runs them in other folders
    points = expand_grid(exp, source)
    fs, root = filesystem(storage)
    exp_dir = f"{root}/{exp.name}"
    exists = fs.get_file_info(f"{exp_dir}/{TUNE_DIR}").type != pa.fs.FileType.NotFound
    experiment_uri = f"{storage.rstrip('/')}/{exp.name}"  # for Tune: a URI keeps its scheme
    tune_uri = f"{experiment_uri}/{TUNE_DIR}"
    resolved, previous = _check_resume(exp, source, storage, exists, resume)
    if exists:
        check_resumable(storage, exp.name)
    trials, configs = trial_records(exp, points, storage, previous)
    ensure_ray()  # only now: a refused storage or config has started nothing
    if any(uses_auto(cfg.trpo) for _, cfg in points):
        print(f"uavbs: {auto_note()}", flush=True)
    _check_resources([cfg for _, cfg in points], source)
    write_atomic(fs, f"{exp_dir}/{CONFIG}", resolved.encode())
    write_trials(storage, exp.name, trials)
    # uavbs checkpoints on purpose as often as its config says: Tune need not warn of it
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "0")
    # Tune's JSON and CSV logs, not its TensorBoard one (set it to 0 to have that too): its
    # tensorboardX imports torch into this driver, ~2 s and ~300 MB, for what the metrics hold
    os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
    # each trial its own resources; the storage of this run, also for trials a restore brings back
    trainable = tune.with_resources(
        tune.with_parameters(run_trial, storage=storage), trial_resources
    )
    log = ProgressLog(exp, storage, trials)
    callbacks = [log, JsonLoggerCallback(), CSVLoggerCallback()]
    param_space = {"trial": tune.grid_search(configs)}
    if exists and resume and tune.Tuner.can_restore(tune_uri):
        with _quiet_about_pending_trials():
            tuner = tune.Tuner.restore(
                tune_uri,
                trainable=trainable,
                resume_unfinished=True,
                resume_errored=True,
                param_space=param_space,
            )
        # Tuner.restore keeps the pickled configs of the original run: attach this run's log,
        # and grid order also to experiments started before GridOrder.
        tuner._local_tuner.get_run_config().callbacks = callbacks
        tuner._local_tuner._tune_config.scheduler = GridOrder()
        tuner._local_tuner._tune_config.reuse_actors = REUSE_TRIAL_PROCESSES
    else:
        tuner = tune.Tuner(
            trainable,
            param_space=param_space,
            tune_config=tune.TuneConfig(
                max_concurrent_trials=exp.max_concurrent_trials or None,
                trial_dirname_creator=_dirname,
                scheduler=GridOrder(),
                reuse_actors=REUSE_TRIAL_PROCESSES,
            ),
            run_config=tune.RunConfig(
                name=TUNE_DIR,
                storage_path=experiment_uri,
                verbose=0,
                callbacks=callbacks,
                failure_config=tune.FailureConfig(max_failures=exp.trial_retries),
                checkpoint_config=tune.CheckpointConfig(num_to_keep=None),  # uavbs prunes
            ),
        )
    with _quiet_about_pending_trials():
        results = tuner.fit()
    record_results(results, trials)
    write_trials(storage, exp.name, trials)
    return trials


@contextlib.contextmanager
def _quiet_about_pending_trials() -> Iterator[None]:
    """Tune reads every trial's results on a restore and at the end of a run, and warns, as
    "failed", of each trial that has not started yet (no results to read): they are not failures.
    Nor is a restored trial without Tune's own logs (`uavbs carry` leaves them behind): they start
    afresh."""
    log = logging.getLogger("ray.tune.analysis.experiment_analysis")
    level = log.level
    log.setLevel(logging.ERROR)
    tune_logs = logging.getLogger("ray.tune.logger.logger")
    tune_logs.addFilter(_no_tune_log_to_restore)
    try:
        yield
    finally:
        log.setLevel(level)
        tune_logs.removeFilter(_no_tune_log_to_restore)


def _no_tune_log_to_restore(record: logging.LogRecord) -> bool:
    return not record.getMessage().startswith("Remote file not found")


def record_results(results: Any, trials: dict[str, dict[str, Any]]) -> None:
    """Each Tune result's status and last metrics into its trials record: ERROR, TERMINATED (all
    its iterations) or INTERRUPTED (stopped early, e.g. by Ctrl+C: `--resume` continues it). A
    trial Tune never started (no config) stays PENDING."""
    for res in results:
        tid = (res.config or {}).get("trial", {}).get("trial_id")
        if not tid or tid not in trials:
            continue
        rec, metrics = trials[tid], res.metrics or {}
        total = json.loads(rec["config"])["trpo"]["iterations"]
        if res.error:
            rec["status"], rec["error"] = "ERROR", str(res.error)[-2000:]
        else:
            done = (metrics.get("iteration") or 0) >= total
            rec["status"], rec["error"] = ("TERMINATED" if done else "INTERRUPTED"), ""
        rec.update({k: metrics[k] for k in REPORTED if k in metrics})
        if "time_total_s" in metrics:  # also for trials that finished in an earlier session
            rec["train_time_s"] = metrics["time_total_s"]


def _check_resume(
    exp: ExperimentConfig, source: str, storage: str, exists: bool, resume: bool
) -> tuple[str, dict[str, dict[str, Any]]]:
    """(the resolved config text, the trials table of the run to resume); refuses a second run
    into the same folder without --resume, and a resume with another config."""
    fs, root = filesystem(storage)
    exp_dir = f"{root}/{exp.name}"
    if exists and not resume:
        raise ConfigError(
            f"{exp_dir} already holds experiment '{exp.name}': pass --resume to continue it, "
            "or choose another name / --storage (nothing was changed)"
        )
    dumped = json.loads(exp.model_dump_json())
    resolved = yaml.safe_dump({"name": dumped.pop("name"), **dumped}, sort_keys=False)
    if not exists:
        return resolved, {}
    stored_text = read_bytes(fs, f"{exp_dir}/{CONFIG}").decode()
    # compared as validated configs, not as text: a field that a newer uavbs added, at its
    # default, is the same experiment
    try:
        stored = ExperimentConfig.model_validate(yaml.safe_load(stored_text))
    except (yaml.YAMLError, ValidationError) as err:
        first = str(err).splitlines()[0]
        raise ConfigError(
            f"{exp_dir}/{CONFIG}: this uavbs cannot read the config the experiment was started "
            f"with ({first}); nothing was changed"
        ) from None
    changed = differences(json.loads(stored.model_dump_json()), dumped | {"name": exp.name})
    if changed:
        raise ConfigError(
            f"{source}: differs from the config experiment '{exp.name}' was started "
            f"with ({exp_dir}/{CONFIG}) in {', '.join(changed)}; --resume needs the same config "
            "(nothing was changed)"
        )
    return resolved, {r["trial_id"]: r for r in read_trials(storage, exp.name)}


def trial_resources(spec: dict[str, Any]) -> tune.PlacementGroupFactory:
    """The placement group of the trial whose Tune config is `spec` (a grid may vary
    `rollout.num_workers`, `worker_cpus` or `learner_cpus` between its trials)."""
    return _resources(TrialConfig.model_validate_json(spec["trial"]["trial_json"]))


def _check_resources(configs: list[TrialConfig], source: str) -> None:
    """Refuse a grid any of whose trials the cluster cannot place: more CPUs than the cluster has,
    or one bundle (the learner, a worker) larger than its largest node. Tune would wait forever."""
    have = ray.cluster_resources().get("CPU", 0.0)
    largest = max(
        (n["Resources"].get("CPU", 0.0) for n in ray.nodes() if n.get("Alive")), default=have
    )
    for cfg in configs:
        resources = _resources(cfg)
        need = resources.required_resources.get("CPU", 0.0)
        bundle = max(b.get("CPU", 0.0) for b in resources.bundles)
        r = cfg.rollout
        what = (
            f"rollout.learner_cpus {r.learner_cpus:g} + num_workers {r.num_workers} × "
            f"worker_cpus {r.worker_cpus:g}"
        )
        if need > have + 1e-9:
            raise ConfigError(
                f"{source}: a trial (seed {cfg.seed}) needs {need:g} CPUs ({what}) but the "
                f"cluster has {have:g}; nothing was started"
            )
        if bundle > largest + 1e-9:
            raise ConfigError(
                f"{source}: a trial (seed {cfg.seed}) has one actor of {bundle:g} CPUs ({what}) "
                f"but the largest node has {largest:g}; nothing was started"
            )


def ensure_ray() -> None:
    """Connect to `RAY_ADDRESS` if set; else start an embedded local Ray on this machine's CPUs,
    whatever other Ray runs here (`address="local"`: never attach to a head found on the machine).
    The first line of the progress log says which."""
    if ray.is_initialized():
        return
    if os.environ.get("RAY_ADDRESS"):
        ray.init(address=os.environ["RAY_ADDRESS"], log_to_driver=True)
        where = f"the Ray cluster at RAY_ADDRESS={os.environ['RAY_ADDRESS']}"
    else:
        ray.init(
            address="local", num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False
        )
        where = "an embedded local Ray (RAY_ADDRESS is not set)"
    print(f"uavbs: running on {where}, {ray.cluster_resources().get('CPU', 0):g} CPUs", flush=True)
