"""Fault injection for the trial's fault handling: rollout workers that die or hang.

Ray workers cannot import this test module, so the tests register it with Ray's cloudpickle to be
sent by value (`register_pickle_by_value`).

Each fault happens once per (marker folder, fault, worker index): the first call it aims at (a
`sample`, or an `evaluate`) leaves a marker file and then dies or hangs; the restarted process
finds the marker and behaves. The folder comes from `UAVBS_FAULT_DIR`, set before Ray starts its
workers.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from uavbs.system.ray_trial import RolloutWorker


def _first_time(kind: str, index: int) -> bool:
    marker = Path(os.environ.get("UAVBS_FAULT_DIR", "/tmp")) / f"{kind}-worker-{index}"
    if marker.exists():
        return False
    marker.touch()
    return True


class CrashingWorker(RolloutWorker):
    """Worker 0 kills its own process in the middle of its first sample (`os._exit`)."""

    def sample(self, weights: dict[str, Any], version: int, num_steps: int) -> Any:
        if self.index == 0 and _first_time("crash", self.index):
            self.sampler.sample(max(1, num_steps // 2))  # mid-iteration
            os._exit(1)
        return super().sample(weights, version, num_steps)


class EvalCrashingWorker(RolloutWorker):
    """Worker 0 kills its own process in the middle of its first evaluation."""

    def evaluate(self, weights: dict[str, Any], version: int, episodes: int, seed: int) -> Any:
        if self.index == 0 and _first_time("eval-crash", self.index):
            os._exit(1)
        return super().evaluate(weights, version, episodes, seed)


class HangingWorker(RolloutWorker):
    """The last worker sleeps through its first sample, far past any sane timeout."""

    def sample(self, weights: dict[str, Any], version: int, num_steps: int) -> Any:
        if self.index > 0 and _first_time("hang", self.index):
            time.sleep(3600)
        return super().sample(weights, version, num_steps)


class NaNRewardWorker(RolloutWorker):
    """Every batch's rewards are NaN from iteration `UAVBS_FAULT_NAN_FROM` (default 2) on."""

    def sample(self, weights: dict[str, Any], version: int, num_steps: int) -> Any:
        import numpy as np
        import pyarrow as pa

        batch, info = super().sample(weights, version, num_steps)
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls < int(os.environ.get("UAVBS_FAULT_NAN_FROM", "2")):
            return batch, info
        i = batch.schema.get_field_index("reward")
        nan = pa.array(np.full(batch.num_rows, np.nan, np.float32))
        return batch.set_column(i, "reward", nan), info


class EveryFaultWorker(CrashingWorker, HangingWorker, EvalCrashingWorker):
    """All three in one trial: worker 0 dies mid-sample, worker 1 sleeps through its first sample,
    and worker 0's next process dies in its first evaluation."""
