"""The Tune function trainable of one trial: a RayTrial, its parquet writer, its checkpoints handed
to Tune, and its scratch folder (removed at the end, or at the next start if the process died)."""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from typing import Any

import pyarrow as pa
from ray import tune

from uavbs.config import TrialConfig
from uavbs.system.checkpoint import CHECKPOINTS_KEPT
from uavbs.system.results import (
    TUNE_CHECKPOINT,
    TUNE_DIR,
    TrialWriter,
    filesystem,
)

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


def run_trial(config: dict[str, Any], storage: str) -> None:
    """The Tune function trainable: one RayTrial, its parquet writer and Tune reports. `storage`
    comes from this run (`tune.with_parameters`), not from the trial's config, which a restore
    reads back from the experiment's state: a folder moved or copied to another machine resumes
    where it now is."""
    import torch
    from ray.tune import Checkpoint

    from uavbs.system.checkpoint import latest_checkpoint, load_checkpoint
    from uavbs.system.ray_trial import RayTrial, TrialCallbacks

    torch.set_num_threads(1)
    config = config["trial"]  # the grid point Tune chose (see `run_experiment`)
    cfg = TrialConfig.model_validate_json(config["trial_json"])
    writer = TrialWriter(storage, config["experiment"], config["trial_id"], config["columns"])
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
                    storage, config["experiment"], config["trial_id"], CHECKPOINTS_KEPT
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
