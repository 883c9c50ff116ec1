"""One trial on a real local Ray: shape, determinism, checkpoints and worker faults."""

import os
import signal
import time

import faults
import pytest
import ray
import torch
from faults import EveryFaultWorker, NaNRewardWorker
from helpers import tiny_trial

from uavbs.config import TrialConfig
from uavbs.system.checkpoint import CheckpointError, latest_checkpoint, load_checkpoint
from uavbs.system.local_trial import NonFiniteUpdateError
from uavbs.system.ray_trial import RayTrial, TrialCallbacks

pytestmark = [pytest.mark.ray, pytest.mark.xdist_group("local-ray")]  # one worker: the module's Ray


@pytest.fixture(scope="module", autouse=True)
def local_ray(tmp_path_factory):
    fault_dir = tmp_path_factory.mktemp("faults")
    os.environ["UAVBS_FAULT_DIR"] = str(fault_dir)
    ray.cloudpickle.register_pickle_by_value(faults)  # Ray's workers cannot import tests/
    ray.init(
        address="local",  # never attach to a head another test module started on this machine
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"UAVBS_FAULT_DIR": str(fault_dir), "RAY_DEDUP_LOGS": "0"}},
    )
    yield
    ray.shutdown()


def _cfg(workers=1, iterations=4, **rollout):
    return tiny_trial(iterations, workers, rollout=rollout)


def _strip(rows):
    """Metrics without wall times (the only thing allowed to differ between runs)."""

    def same(v):
        return "NaN" if isinstance(v, float) and v != v else v

    return [
        {k: same(v) for k, v in r.items() if not k.startswith(("time_", "trpo_time"))} for r in rows
    ]


def test_trial_shape_metrics_and_evaluation(tmp_path):
    cfg = _cfg(workers=2, iterations=2)
    evals, rows = [], []
    trial = RayTrial(cfg, checkpoint_dir=str(tmp_path))
    try:
        trial.run(TrialCallbacks(on_row=rows.append, on_eval=lambda it, b: evals.append((it, b))))
    finally:
        trial.shutdown()
    assert [r["iteration"] for r in rows] == [1, 2]
    assert rows[-1]["env_steps"] == 2 * 160
    for key in (
        "reward",
        "speed",
        "h",
        "distance",
        "delta_r",
        "log_sum_snr",
        "speed_violation",
        "boundary_violation",
        "trpo_kl",
        "trpo_accepted",
        "time_sample",
        "time_update",
        "time_broadcast",
    ):
        assert key in rows[0] and rows[0][key] == rows[0][key], key  # present and not NaN
    assert [it for it, _ in evals] == [2]
    b = evals[0][1]
    assert b.num_rows == 2 * 30 and set(b.column("episode").to_pylist()) == {0, 1}
    assert latest_checkpoint(tmp_path).endswith("checkpoint_000002.pt")


def test_same_seed_same_metrics_checkpoint_resume_is_exact_and_another_stream_format_is_refused(
    tmp_path,
):
    cfg = _cfg(workers=1, iterations=4)
    runs = []
    for run in range(2):
        trial = RayTrial(cfg, checkpoint_dir=str(tmp_path / f"run{run}"))
        try:
            runs.append(trial.run())
        finally:
            trial.shutdown()
    assert _strip(runs[0]) == _strip(runs[1])
    # resume from the iteration-2 checkpoint of run 0: same numbering, same numbers
    ck = str(tmp_path / "run0" / "checkpoint_000002.pt")
    trial = RayTrial(cfg, checkpoint_dir=str(tmp_path / "resumed"), resume_from=ck)
    try:
        resumed = trial.run()
    finally:
        trial.shutdown()
    assert [r["iteration"] for r in resumed] == [3, 4]
    assert _strip(resumed) == _strip(runs[0][2:])
    # the same checkpoint as an older uavbs wrote it, its env streams of another format: one clear
    # error naming it, before any work
    state = torch.load(ck, weights_only=True)
    del state["workers"][0]["env"]["streams"]["format"]
    old = tmp_path / "old" / "checkpoint_000002.pt"
    old.parent.mkdir()
    torch.save(state, old)
    with pytest.raises(
        CheckpointError, match=rf"{old}: cannot be restored: env streams: saved as 'pcg64-1'"
    ):
        RayTrial(cfg, checkpoint_dir=str(tmp_path / "refused"), resume_from=str(old))


def test_a_recurrent_trial_resumes_exactly_with_its_workers_policy_states(tmp_path):
    base = _cfg(workers=2, iterations=3)
    trpo = {"policy": "gru", "fvp": "double_backprop", "recurrent_size": 8, "bptt_length": 10}
    env = {"observe_odometry": True, "max_steps": 30}
    cfg = TrialConfig.model_validate(
        base.model_dump()
        | {"trpo": base.trpo.model_dump() | trpo, "env": base.env.model_dump() | env}
    )
    trial = RayTrial(cfg, checkpoint_dir=str(tmp_path / "run"))
    try:
        rows = trial.run()
    finally:
        trial.shutdown()
    state = torch.load(tmp_path / "run" / "checkpoint_000002.pt", weights_only=True)
    assert all(w["policy_state"].shape == (8, 8) for w in state["workers"])
    assert any(w["policy_state"].abs().sum() > 0 for w in state["workers"])  # mid-episode
    trial = RayTrial(
        cfg,
        checkpoint_dir=str(tmp_path / "resumed"),
        resume_from=str(tmp_path / "run" / "checkpoint_000002.pt"),
    )
    try:
        resumed = trial.run()
    finally:
        trial.shutdown()
    assert _strip(resumed) == _strip(rows[2:])


def test_a_trial_outlives_a_crash_a_hang_and_a_death_in_evaluation_and_loses_no_row():
    # iteration 1: worker 0 dies mid-sample while worker 1 sleeps past the timeout; both are
    # restarted and sampled again. Worker 0's new process then dies in the evaluation after
    # iteration 2, and is restarted and evaluated again.
    cfg = _cfg(workers=2, iterations=3, sample_timeout_s=8.0)
    evals = []
    trial = RayTrial(cfg, worker_cls=EveryFaultWorker)
    try:
        rows = trial.run(TrialCallbacks(on_eval=lambda it, b: evals.append((it, b.num_rows))))
    finally:
        trial.shutdown()
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    assert "worker 0 died" in rows[0]["events"] and "worker 1 timed out" in rows[0]["events"]
    assert [r["worker_restarts"] for r in rows] == [2, 2, 3]
    assert rows[1]["events"] == ""
    assert [it for it, _ in evals] == [2, 3] and all(n == 2 * 30 for _, n in evals)
    # recorded on the next iteration's row: the evaluation ran after iteration 2's row
    assert "worker 0 died" in rows[2]["events"] and "during evaluation" in rows[2]["events"]
    assert rows[-1]["env_steps"] == 3 * 160
    assert all(r["reward"] == r["reward"] for r in rows)


def test_worker_killed_between_iterations_is_detected_recorded_and_reseeded():
    from uavbs.system.sampler import worker_seed

    cfg = _cfg(workers=2, iterations=3)
    trial = RayTrial(cfg)
    try:
        first = trial.step()
        pid = ray.get(trial.slots[1].actor.pid.remote())
        os.kill(pid, signal.SIGKILL)  # between two sample calls: Ray restarts it unasked
        deadline = time.time() + 120
        while time.time() < deadline:  # until the new process answers, before the next call
            try:
                if ray.get(trial.slots[1].actor.pid.remote(), timeout=10) != pid:
                    break
            except ray.exceptions.RayActorError:
                time.sleep(0.2)
        else:
            pytest.fail("Ray did not restart the killed worker within 120 s")
        second, third = trial.step(), trial.step()
        seeds = ray.get([s.actor.stream_seed.remote() for s in trial.slots])
        new_pid = ray.get(trial.slots[1].actor.pid.remote())
    finally:
        trial.shutdown()
    assert first["worker_restarts"] == 0 and first["events"] == ""
    assert (
        second["worker_restarts"] == 1 and "worker 1 had been restarted by Ray" in second["events"]
    )
    assert "incarnation 1" in second["events"] and third["events"] == ""
    assert new_pid != pid and [r["iteration"] for r in (first, second, third)] == [1, 2, 3]
    # the new process draws the streams of (seed, worker 1, restart 1), not worker 1's again
    assert seeds == [worker_seed(cfg.seed, 0), worker_seed(cfg.seed, 1, 1)]
    assert seeds[1] != worker_seed(cfg.seed, 1)


def test_malformed_checkpoint_is_one_clear_error(tmp_path):
    bad = tmp_path / "checkpoint_000001.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=str(bad)):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="no such"):
        load_checkpoint(tmp_path / "missing.pt")
    torch.save({"iteration": 1}, bad)
    with pytest.raises(CheckpointError, match="missing"):
        load_checkpoint(bad)


def test_repeated_non_finite_updates_fail_the_trial_naming_the_quantity(tmp_path):
    # an env that emits NaN used to run all its iterations, every update rejected, and end as if
    # it had finished
    cfg = _cfg(iterations=8).model_copy(deep=True)
    rows = []
    trial = RayTrial(cfg, worker_cls=NaNRewardWorker)  # NaN rewards from the 2nd batch on
    try:
        with pytest.raises(
            NonFiniteUpdateError,
            match=r"iterations 2-4: 3 consecutive .* at iteration 2: non-finite rewards in the batch",
        ):
            trial.run(TrialCallbacks(on_row=rows.append))
    finally:
        trial.shutdown()
    assert [r["trpo_nonfinite"] for r in rows] == [False, True, True, True]
