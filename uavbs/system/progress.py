"""What a running grid tells its user: one progress line per trial, the trials table kept up to date
(retries and errors included), and the order in which waiting trials start."""

from __future__ import annotations

import collections
import re
import statistics
import time
from typing import Any

from ray import tune
from ray.tune.experiment import Trial
from ray.tune.schedulers import FIFOScheduler

from uavbs.config import ExperimentConfig
from uavbs.system.results import write_trials
from uavbs.system.trainable import REPORTED

PROGRESS_EVERY_S = 10.0  # a progress line per trial at most this often (and on every finish)
ETA_WINDOW = 50  # the ETA is the median time of a trial's latest this many iterations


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
