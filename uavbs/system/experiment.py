"""Experiment grids on Ray Tune: one Tune trial per (config, seed) grid point.

Tune provides what a scheduler must not get wrong: a placement group per trial (so the
trial's learner and workers are reserved together), retries that resume from the trial's
last checkpoint (`FailureConfig`), and experiment restore (`--resume`: finished trials
are not rerun, unfinished ones continue from their checkpoints). Hand-written here: the
parquet results (`uavbs.system.results`), the one-line-per-trial progress log, and the
`trials` table.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import os
import re
import shutil
import statistics
import tempfile
import time
from collections.abc import Iterator
from typing import Any

import pyarrow as pa
import ray
import yaml
from pydantic import ValidationError
from ray import tune
from ray.tune.experiment import Trial
from ray.tune.schedulers import FIFOScheduler

from uavbs.config import ConfigError, ExperimentConfig, TrialConfig, differences, expand_grid
from uavbs.learn.precision import auto_note, uses_auto
from uavbs.system.checkpoint import CHECKPOINTS_KEPT
from uavbs.system.results import (
    CONFIG,
    TUNE_CHECKPOINT,
    TUNE_DIR,
    TrialWriter,
    filesystem,
    read_trials,
    resolve_storage,
    write_atomic,
    write_trials,
)

PROGRESS_EVERY_S = 10.0  # a progress line per trial at most this often (and on every finish)
ETA_WINDOW = 50  # the ETA is the median time of a trial's latest this many iterations
# Metrics reported to Tune (and shown in the progress log); the full rows go to parquet.
REPORTED = (
    "iteration",
    "env_steps",
    "reward",
    "delta_r",
    "distance",
    "h",
    "episode_return",
    "time_iteration",
)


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
                "storage": storage,
                "experiment": exp.name,
            }
        )
    return trials, configs


def run_trial(config: dict[str, Any]) -> None:
    """The Tune function trainable: one RayTrial, its parquet writer and Tune reports."""
    import torch
    from ray.tune import Checkpoint

    from uavbs.system.checkpoint import latest_checkpoint, load_checkpoint
    from uavbs.system.ray_trial import RayTrial, TrialCallbacks

    torch.set_num_threads(1)
    config = config["trial"]  # the grid point Tune chose (see `run_experiment`)
    cfg = TrialConfig.model_validate_json(config["trial_json"])
    writer = TrialWriter(
        config["storage"], config["experiment"], config["trial_id"], config["columns"]
    )
    work = scratch_dir()  # this trial's local files; Tune copies each checkpoint to storage
    resume_from = None
    ckpt = tune.get_checkpoint()
    if ckpt is not None:
        resume_from = latest_checkpoint(ckpt.to_directory(os.path.join(work, "restored")))
    if resume_from:
        writer.truncate_after(int(load_checkpoint(resume_from)["iteration"]))
    else:
        writer.clear()  # a trial that restarts from scratch leaves no stale rows behind
    trial = RayTrial(cfg, checkpoint_dir=os.path.join(work, "checkpoints"), resume_from=resume_from)
    pending: dict[str, str] = {}

    def on_checkpoint(it: int, path: str) -> None:
        writer.flush()  # rows first, then the checkpoint that vouches for them
        out = os.path.join(work, f"report-{it:06d}")
        os.makedirs(out)
        os.replace(path, os.path.join(out, os.path.basename(path)))
        pending["checkpoint"] = out

    callbacks = TrialCallbacks(
        on_row=writer.add_row, on_eval=writer.add_eval, on_checkpoint=on_checkpoint
    )
    try:
        while trial.iteration < cfg.trpo.iterations:
            row = trial.step(callbacks)
            metrics = {k: row[k] for k in REPORTED if k in row}
            metrics["iterations_total"] = cfg.trpo.iterations
            out = pending.pop("checkpoint", None)
            checkpoint = Checkpoint.from_directory(out) if out else None
            tune.report(metrics, checkpoint=checkpoint)  # persists the checkpoint before it returns
            if out:
                shutil.rmtree(out)  # Tune holds its copy in storage now
                prune_checkpoints(
                    config["storage"], config["experiment"], config["trial_id"], CHECKPOINTS_KEPT
                )
    finally:
        trial.shutdown()
        shutil.rmtree(work, ignore_errors=True)


SCRATCH_PREFIX = "uavbs-trial-"


def scratch_dir() -> str:
    """A new local folder for one trial process (`uavbs-trial-<pid>-…` in the temp dir), after
    removing those of processes that no longer run (a trial killed by Ctrl+C, a crash or Tune's
    stop never reaches its own clean-up)."""
    root = tempfile.gettempdir()
    for name in os.listdir(root):
        m = re.fullmatch(re.escape(SCRATCH_PREFIX) + r"(\d+)-\w+", name)
        if m and not _alive(int(m[1])):
            shutil.rmtree(os.path.join(root, name), ignore_errors=True)
    return tempfile.mkdtemp(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    return True


class ProgressLog(tune.Callback):
    """One line per trial: iteration / total, latest delta_r and reward, ETA; and the trials table."""

    def __init__(self, exp: ExperimentConfig, storage: str, trials: dict[str, dict[str, Any]]):
        self.exp, self.storage, self.trials = exp, storage, trials
        self.last_print: dict[str, float] = {}
        self.started: dict[str, float] = {}
        self.recent: dict[str, collections.deque[float]] = {}  # the latest iterations' seconds

    def _tid(self, trial: Any) -> str:
        return trial.config["trial"]["trial_id"]

    def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self.started.setdefault(self._tid(trial), time.time())

    def on_trial_result(
        self, iteration: int, trials: list, trial: Any, result: dict, **info: Any
    ) -> None:
        tid = self._tid(trial)
        rec = self.trials[tid]
        rec.update({k: result.get(k) for k in REPORTED if k in result})
        rec["status"] = "RUNNING"
        # Tune's running time of the trial, summed over every session that resumed it
        rec["train_time_s"] = result.get("time_total_s")
        now = time.time()
        total = result.get("iterations_total", 0)
        recent = self.recent.setdefault(tid, collections.deque(maxlen=ETA_WINDOW))
        recent.append(float(result.get("time_iteration") or 0.0))
        if (
            now - self.last_print.get(tid, 0.0) >= PROGRESS_EVERY_S
            or result.get("iteration") == total
        ):
            self.last_print[tid] = now
            it = result.get("iteration", 0)
            eta = (total - it) * statistics.median(recent)  # not thrown by one slow iteration
            print(
                f"[{time.strftime('%H:%M:%S')}] {tid}: iteration {it}/{total} {progress_numbers(result)} "
                f"ETA {eta / 60:.1f} min",
                flush=True,
            )

    def _finish(self, trial: Any, status: str, error: str = "") -> None:
        tid = self._tid(trial)
        rec = self.trials[tid]
        rec["status"], rec["error"] = status, error
        rec["wall_time_s"] = time.time() - self.started.get(tid, time.time())  # this session's
        write_trials(self.storage, self.exp.name, self.trials)
        print(
            f"[{time.strftime('%H:%M:%S')}] {tid}: {status}"
            + (f" ({error.splitlines()[0]})" if error else ""),
            flush=True,
        )

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._finish(trial, "TERMINATED")

    def on_trial_recover(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        """A failure Tune retries (`trial_retries`): counted and named in the trials table."""
        tid = self._tid(trial)
        rec = self.trials[tid]
        cause = _last_error(trial)
        rec["retries"] = int(rec.get("retries") or 0) + 1
        rec["last_failure"] = cause[-500:]
        rec["status"] = "RETRYING"
        write_trials(self.storage, self.exp.name, self.trials)
        print(
            f"[{time.strftime('%H:%M:%S')}] {tid}: failed ({cause[:200]}); retry "
            f"{rec['retries']} of {self.exp.trial_retries}, from its last checkpoint",
            flush=True,
        )

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._finish(trial, "ERROR", _last_error(trial))


def _last_error(trial: Any) -> str:
    """The last line of the trial's latest error, as Tune stored it (e.g. `ray.exceptions.
    ActorDiedError: The actor died …`), or "error" where Tune has none."""
    try:  # Tune appends each failure to the trial's local error file before the callbacks
        with open(trial.error_file) as f:
            err = f.read()
    except (OSError, TypeError, AttributeError):  # none written: say only that it failed
        err = ""
    lines = [line.strip() for line in err.splitlines() if line.strip()]
    return next(
        (line for line in reversed(lines) if "Error" in line), lines[-1] if lines else "error"
    )[-2000:]


def progress_numbers(result: dict[str, Any]) -> str:
    """Δr and reward per slot for a uavbs env; the episode return for any other env (no Δr)."""
    nan = float("nan")
    delta_r = result.get("delta_r")
    if delta_r is not None and delta_r == delta_r:
        return f"delta_r={delta_r:.3f} reward={result.get('reward', nan):.3f}"
    return f"episode_return={result.get('episode_return', nan):.1f}"


class GridOrder(FIFOScheduler):
    """FIFO in grid order: the waiting trial with the lowest grid index runs next, also after a
    restore, where Tune re-queues the restored trials newest result first (so a resumed grid ran
    seed 2 before seed 1). Pending before paused, as Tune's FIFO."""

    def choose_trial_to_run(self, tune_controller: Any) -> Trial | None:
        waiting = [
            t for t in tune_controller.get_trials() if t.status in (Trial.PENDING, Trial.PAUSED)
        ]
        if not waiting:
            return None
        return min(waiting, key=lambda t: (t.status != Trial.PENDING, grid_index(t)))


def grid_index(trial: Any) -> int:
    """The grid index in a Tune trial's uavbs id (`t003_…` → 3)."""
    return int(re.match(r"t(\d+)", trial.config["trial"]["trial_id"]).group(1))


def prune_checkpoints(storage: str, experiment: str, trial_id: str, keep: int) -> list[str]:
    """Delete all but the newest `keep` of a trial's Tune checkpoint folders; their names."""
    fs, root = filesystem(storage)
    trial_dir = f"{root}/{experiment}/{TUNE_DIR}/{trial_id}"
    found = sorted(
        (
            info.base_name
            for info in fs.get_file_info(pa.fs.FileSelector(trial_dir, allow_not_found=True))
            if info.type == pa.fs.FileType.Directory and TUNE_CHECKPOINT.fullmatch(info.base_name)
        ),
    )
    for name in found[:-keep]:
        fs.delete_dir(f"{trial_dir}/{name}")
    return found[:-keep]


def _dirname(trial: Any) -> str:
    return trial.config["trial"]["trial_id"]


def _resources(cfg: TrialConfig) -> tune.PlacementGroupFactory:
    """Bundle 0 runs the trial driver (Tune's trainable), bundle 1 the learner, then one per worker;
    in all `learner_cpus + num_workers·worker_cpus` CPUs (1 by default)."""
    from uavbs.system.ray_trial import DRIVER_CPUS, learner_actor_cpus

    r = cfg.rollout
    bundles = [{"CPU": DRIVER_CPUS}, {"CPU": learner_actor_cpus(cfg)}] + [
        {"CPU": r.worker_cpus}
    ] * max(1, r.num_workers)
    return tune.PlacementGroupFactory(bundles)


def run_experiment(
    exp: ExperimentConfig, source: str, storage: str, resume: bool = False
) -> dict[str, dict]:
    """Run (or `resume`) every trial of `exp`; results under `<storage>/<exp.name>/`."""
    storage = resolve_storage(storage)  # as the trials see it: Tune runs them in other folders
    points = expand_grid(exp, source)
    if any(uses_auto(cfg.trpo) for _, cfg in points):
        print(f"uavbs: {auto_note()}", flush=True)
    fs, root = filesystem(storage)
    exp_dir = f"{root}/{exp.name}"
    tune_path = f"{exp_dir}/{TUNE_DIR}"
    exists = fs.get_file_info(tune_path).type != pa.fs.FileType.NotFound
    resolved, previous = _check_resume(exp, source, storage, exists, resume)
    trials, configs = trial_records(exp, points, storage, previous)
    _check_resources([cfg for _, cfg in points], source)
    write_atomic(fs, f"{exp_dir}/{CONFIG}", resolved.encode())
    write_trials(storage, exp.name, trials)
    # uavbs checkpoints on purpose as often as its config says: Tune need not warn of it
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "0")
    trainable = tune.with_resources(run_trial, trial_resources)  # each trial its own
    log = ProgressLog(exp, storage, trials)
    param_space = {"trial": tune.grid_search(configs)}
    if exists and resume and tune.Tuner.can_restore(tune_path):
        with _quiet_about_pending_trials():
            tuner = tune.Tuner.restore(
                tune_path,
                trainable=trainable,
                resume_unfinished=True,
                resume_errored=True,
                param_space=param_space,
            )
        # Tuner.restore keeps the pickled configs of the original run: attach this run's log,
        # and grid order also to experiments started before GridOrder.
        tuner._local_tuner.get_run_config().callbacks = [log]
        tuner._local_tuner._tune_config.scheduler = GridOrder()
    else:
        tuner = tune.Tuner(
            trainable,
            param_space=param_space,
            tune_config=tune.TuneConfig(
                max_concurrent_trials=exp.max_concurrent_trials or None,
                trial_dirname_creator=_dirname,
                scheduler=GridOrder(),
            ),
            run_config=tune.RunConfig(
                name=TUNE_DIR,
                storage_path=f"{resolve_storage(storage).rstrip('/')}/{exp.name}",
                verbose=0,
                callbacks=[log],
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
    "failed", of each trial that has not started yet (no results to read): they are not failures."""
    log = logging.getLogger("ray.tune.analysis.experiment_analysis")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log.setLevel(level)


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
    with fs.open_input_stream(f"{exp_dir}/{CONFIG}") as f:
        stored_text = f.read().decode()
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
