"""Grids through `uavbs train` on an embedded Ray: parquet results, refusal to clobber, resume."""

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import pytest
from helpers import run_uavbs, start_uavbs, tiny_experiment

from uavbs.system.checkpoint import CHECKPOINTS_KEPT
from uavbs.system.trainable import prune_checkpoints

pytestmark = pytest.mark.ray
GRID = "  seed: [0, 1]\n  rollout.num_workers: [1, 2]\n"


@pytest.mark.long
def test_grid_writes_tidy_parquet_places_every_trial_and_refuses_to_clobber(
    tmp_path, stale_cluster_file
):
    # one embedded run checks the grid's results and what the runs around it must not do:
    # - a head that died here left /tmp/ray/ray_current_cluster; without RAY_ADDRESS the run is
    #   embedded all the same;
    # - every trial's placement group was sized from grid point 0, so a 2-worker trial waited
    #   forever for its second worker; and every checkpoint left a copy in the temp dir
    tmp = Path(tempfile.mkdtemp(prefix="uv-"))  # short: Ray's own socket paths stay in /tmp
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(tiny_experiment("tiny", 3, grid=GRID))
    try:
        # a relative --storage, as the README's main job has
        proc = run_uavbs(
            "train",
            cfg,
            "--storage",
            "res",
            cwd=tmp_path,
            timeout=300,
            env={"TMPDIR": str(tmp), "RAY_TMPDIR": "/tmp"},
        )
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
        left = [p.name for p in tmp.iterdir() if p.name.startswith(("uavbs-", "checkpoint_tmp"))]
        assert left == []  # scratch folders and checkpoint copies gone (torch's caches may stay)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    assert "4/4 trials finished" in proc.stdout
    assert proc.stdout.startswith(
        "uavbs: running on an embedded local Ray (RAY_ADDRESS is not set)"
    )
    assert (
        "snapshotting has been triggered" not in proc.stdout + proc.stderr
    )  # checkpoints on purpose
    assert "iteration 3/3" in proc.stdout  # the progress log, one line per trial
    exp = tmp_path / "res" / "tiny"
    m = pd.read_parquet(exp / "metrics")
    assert len(m) == 4 * 3
    assert sorted(m.groupby("trial_id").iteration.apply(list).tolist()) == [[1, 2, 3]] * 4
    for col in (
        "trial_id",
        "rollout.num_workers",
        "seed",
        "reward",
        "delta_r",
        "distance",
        "h",
        "speed",
        "log_sum_snr",
        "speed_violation",
        "boundary_violation",
        "episode_return",
        "trpo_kl",
        "env_steps",
        "time_sample",
    ):
        assert col in m.columns, col
    assert set(m["seed"]) == {0, 1}
    workers = m["worker_nodes"].str.count(",") + 1  # every row of a 2-worker trial had both
    assert (workers == m["rollout.num_workers"]).all() and set(workers) == {1, 2}
    traj = pd.read_parquet(exp / "trajectories")
    assert {"x", "y", "h", "delta_r", "iteration", "trial_id", "step"} <= set(traj.columns)
    assert set(traj.iteration) == {2, 3}
    trials = pd.read_parquet(exp / "trials.parquet")
    assert len(trials) == 4 and set(trials.status) == {"TERMINATED"}
    assert (exp / "config.yaml").is_file()
    before = {p: p.stat().st_mtime_ns for p in (exp / "metrics").iterdir()}
    again = run_uavbs("train", cfg, "--storage", tmp_path / "res")
    assert again.returncode != 0 and "--resume" in again.stderr
    assert "running on" not in again.stdout  # refused before Ray started
    assert before == {p: p.stat().st_mtime_ns for p in (exp / "metrics").iterdir()}  # untouched
    cfg.write_text(tiny_experiment("tiny", 4, grid=GRID))
    changed = run_uavbs("train", cfg, "--storage", tmp_path / "res", "--resume")
    assert changed.returncode != 0 and "differs from the config" in changed.stderr
    assert before == {p: p.stat().st_mtime_ns for p in (exp / "metrics").iterdir()}


def test_a_trial_the_cluster_cannot_place_is_refused_before_anything_starts(monkeypatch, tmp_path):
    from uavbs.config import ConfigError, expand_grid, load_experiment
    from uavbs.system import experiment

    cfg = tmp_path / "big.yaml"
    cfg.write_text(tiny_experiment("big", 2, grid="  rollout.num_workers: [1, 2]\n"))
    configs = [c for _, c in expand_grid(load_experiment(cfg), str(cfg))]
    node = {"Alive": True, "Resources": {"CPU": 1.0}}
    monkeypatch.setattr(experiment.ray, "cluster_resources", lambda: {"CPU": 1.0})
    monkeypatch.setattr(experiment.ray, "nodes", lambda: [node])
    experiment._check_resources(configs[:1], str(cfg))  # 0.5 + 1 × 0.5 CPUs: fits
    with pytest.raises(ConfigError, match=r"big.yaml: a trial .* needs 1.5 CPUs .* cluster has 1;"):
        experiment._check_resources(configs, str(cfg))  # the second trial's 2 workers do not
    monkeypatch.setattr(experiment.ray, "cluster_resources", lambda: {"CPU": 2.0})
    monkeypatch.setattr(
        experiment.ray, "nodes", lambda: [{"Alive": True, "Resources": {"CPU": 0.4}}] * 5
    )
    with pytest.raises(ConfigError, match=r"one actor of 0.5 CPUs .* largest node has 0.4"):
        experiment._check_resources(configs[:1], str(cfg))


def test_scratch_dirs_of_dead_trial_processes_are_removed(monkeypatch, tmp_path):
    from uavbs.system import trainable

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    stale = tmp_path / f"uavbs-trial-{int(dead.stdout)}-abc123"
    live = tmp_path / f"uavbs-trial-{os.getpid()}-def456"
    other = tmp_path / "uavbs-trial-notes"
    for d in (stale, live, other):
        (d / "checkpoints").mkdir(parents=True)
    mine = Path(trainable.scratch_dir())
    assert mine.parent == tmp_path and mine.name.startswith(f"uavbs-trial-{os.getpid()}-")
    assert not stale.exists() and live.exists() and other.exists()


def _descendants(pid: int) -> list[int]:
    """Every live process below `pid` (read from /proc): this test's own Ray, nobody else's."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _pull_the_plug(proc: subprocess.Popen) -> None:
    """SIGKILL a run and every process below it at once, as a power cut would, and return when all
    are gone. Killing the driver's process group alone let a trial actor outside that group live
    on for seconds and write into the folder after the test had moved it."""
    tree: set[int] = set()
    while new := {proc.pid, *_descendants(proc.pid)} - tree:  # frozen first: none forks again
        for pid in new:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGSTOP)
        tree |= new
    for pid in tree:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 60
    while time.time() < deadline and any(_alive(pid) for pid in tree):
        time.sleep(0.1)
    assert not any(_alive(pid) for pid in tree), "processes of the killed run outlived SIGKILL"


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@pytest.mark.long
def test_a_grid_outlives_a_power_cut_a_ctrl_c_and_a_move_to_another_machine(tmp_path):
    # one grid, three interruptions in a row, each of which a user meets: the plug pulled mid-run,
    # the folder moved and resumed there, Ctrl+C, then carried to a second machine and finished
    from uavbs.system.carry import carry_experiment

    cfg = tmp_path / "long.yaml"  # 3 trials of 1 CPU on 2: one is pending when the plug is pulled
    cfg.write_text(tiny_experiment("long", 16, grid="  seed: [0, 1, 2]\n"))
    storage = tmp_path / "machine-a"
    proc = start_uavbs("train", cfg, "--storage", storage, start_new_session=True)
    tune_dir = storage / "long" / "tune"

    def two_checkpoints() -> list[Path]:
        return [d for d in tune_dir.glob("t0*") if len(list(d.glob("checkpoint_*"))) >= 2]

    deadline = time.time() + 300
    while time.time() < deadline and not two_checkpoints():  # then pull the plug
        time.sleep(0.2)
    assert two_checkpoints(), "no trial reached its second checkpoint within 300 s"
    assert proc.poll() is None, "the grid finished before it could be interrupted"
    _pull_the_plug(proc)
    partial = pd.read_parquet(storage / "long" / "metrics")  # whole chunks from iteration 1
    for its in partial.groupby("trial_id").iteration.apply(sorted):
        assert its == list(range(1, len(its) + 1))

    # resumed where the folder now is: every row and checkpoint goes there (the restored trial
    # configs name the old path); Ctrl+C once the trial that was pending has a checkpoint
    moved = tmp_path / "moved"
    storage.rename(moved)
    storage, tune_dir = moved, moved / "long" / "tune"
    proc = start_uavbs(
        "train", cfg, "--storage", storage, "--resume", start_new_session=True, text=True
    )
    deadline = time.time() + 300
    while time.time() < deadline and not list(tune_dir.glob("t002*/checkpoint_*")):
        time.sleep(0.2)
    assert proc.poll() is None, "the grid finished before it could be stopped"
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl+C in its terminal: Tune writes its state as it stops
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 130, out[-3000:]
    assert f"--storage {storage} --resume" in out, out[-3000:]
    for bad in (
        "Traceback",
        "snapshotting has been triggered",
        "Error handling checkpoint",  # Tune's own pruning, restored from a stale state
        "Failed to fetch metrics",  # a trial not started yet
    ):
        assert bad not in out, out[-3000:]
    assert not (tmp_path / "machine-a").exists()
    status = set(pd.read_parquet(storage / "long" / "trials.parquet").status)
    # a trial that ran all its iterations before the signal landed is TERMINATED, and is
    # carried as one
    assert status <= {"INTERRUPTED", "PENDING", "TERMINATED"} and "INTERRUPTED" in status

    carried = carry_experiment(str(storage), "long", str(tmp_path / "repo" / "carried"))
    assert carried.trials and all(t.iteration >= 2 for t in carried.trials)
    files = {p.relative_to(carried.folder).as_posix() for p in carried.folder.rglob("*")}
    for t in carried.trials:  # one checkpoint per trial, the rows up to it, none of Tune's logs
        ours = [f for f in files if f.startswith(f"tune/{t.trial_id}/") and f.endswith(".pt")]
        assert len(ours) == 1 and f"metrics/{t.trial_id}-000001-{t.iteration:06d}.parquet" in files
    assert not [f for f in files if f.endswith(("result.json", "progress.csv"))]
    shutil.rmtree(storage)  # the first machine is gone
    machine_b = tmp_path / "machine-b"
    shutil.copytree(carried.folder, machine_b / "long")
    # a checkpoint broken on the way is one clear error naming it, before anything starts
    ckpt = next((machine_b / "long" / "tune").rglob("*.pt"))
    whole = ckpt.read_bytes()
    ckpt.write_bytes(whole[: len(whole) // 2])
    broken = run_uavbs("train", cfg, "--storage", machine_b, "--resume")
    assert broken.returncode == 2 and str(ckpt) in broken.stderr, broken.stderr[-3000:]
    assert "Traceback" not in broken.stderr and "trials finished" not in broken.stdout
    ckpt.write_bytes(whole)
    # the carried config.yaml is the run's resolved config: it resumes as the original file does
    resumed = run_uavbs(
        "train", machine_b / "long" / "config.yaml", "--storage", machine_b, "--resume"
    )
    out = resumed.stdout + resumed.stderr
    assert resumed.returncode == 0, out[-3000:]
    assert not storage.exists() and "Remote file not found" not in out, out[-3000:]
    assert "Error handling checkpoint" not in out and "snapshotting has been triggered" not in out
    m = pd.read_parquet(machine_b / "long" / "metrics")
    counts = m.groupby(["trial_id", "iteration"]).size()
    assert (counts == 1).all(), counts[counts != 1]  # none lost, none twice
    assert sorted(m.groupby("trial_id").iteration.apply(list).tolist()) == [list(range(1, 17))] * 3
    trials = pd.read_parquet(machine_b / "long" / "trials.parquet")
    assert (trials.status == "TERMINATED").all() and (trials.train_time_s > 0).all()
    for t in carried.trials:  # the carried checkpoint and those made here, the newest kept
        kept = list((machine_b / "long" / "tune" / t.trial_id).glob("checkpoint_*"))
        assert len(kept) == min(CHECKPOINTS_KEPT, 1 + (16 - t.iteration) // 2), (t, kept)


@pytest.mark.long
def test_a_killed_learner_is_retried_by_tune_from_its_checkpoint_without_lost_rows(tmp_path):
    cfg = tmp_path / "crash.yaml"
    cfg.write_text(tiny_experiment("crash", 10, grid="  seed: [0]\n"))
    storage = tmp_path / "res"
    proc = start_uavbs("train", cfg, "--storage", storage, start_new_session=True)
    try:
        trial_dir = storage / "crash" / "tune"
        deadline, learner = time.time() + 300, None
        while time.time() < deadline and learner is None:  # a checkpoint, then kill the learner
            if list(trial_dir.glob("t0*/checkpoint_*")):
                learner = next(
                    (p for p in _descendants(proc.pid) if "ray::LearnerActor" in _cmdline(p)), None
                )
            time.sleep(0.1)
        assert learner is not None, "no learner actor with a checkpoint behind it within 300 s"
        assert proc.poll() is None, "the trial finished before its learner could be killed"
        os.kill(learner, signal.SIGKILL)
        out = proc.communicate(timeout=300)[0].decode()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, out[-3000:]
    assert "1/1 trials finished" in out and "retry 1 of 2, from its last checkpoint" in out, out
    m = pd.read_parquet(storage / "crash" / "metrics")
    assert sorted(m.iteration) == list(range(1, 11))  # none lost, none twice
    trials = pd.read_parquet(storage / "crash" / "trials.parquet").iloc[0]
    assert trials.status == "TERMINATED" and trials.retries == 1
    assert "ActorDiedError" in trials.last_failure or "died" in trials.last_failure, trials


def test_carry_refuses_a_folder_without_an_experiment_or_a_checkpoint(tmp_path):
    from uavbs.system.carry import carry_experiment
    from uavbs.system.results import ResultsError

    with pytest.raises(ResultsError, match="not an experiment folder"):
        carry_experiment(str(tmp_path), "nothing", str(tmp_path / "to"))
    exp = tmp_path / "res" / "e"
    (exp / "tune").mkdir(parents=True)
    (exp / "config.yaml").write_text("name: e\n")
    (exp / "trials.parquet").write_bytes(b"")
    with pytest.raises(ResultsError, match="no Tune experiment state"):
        carry_experiment(str(tmp_path / "res"), "e", str(tmp_path / "to"))
    assert not (tmp_path / "to").exists()
    with pytest.raises(ResultsError, match="own storage"):
        carry_experiment(str(tmp_path / "res"), "e", str(tmp_path / "res"))
    export = tmp_path / "runs" / "e"  # an export of the experiment is never replaced by a carry
    (export / "policies").mkdir(parents=True)
    with pytest.raises(ResultsError, match="other than a carry"):
        carry_experiment(str(tmp_path / "res"), "e", str(tmp_path / "runs"))
    assert [p.name for p in export.iterdir()] == ["policies"]


def test_record_results_tells_finished_from_interrupted_and_never_started():
    from types import SimpleNamespace

    from uavbs.system.experiment import record_results

    config = '{"trpo": {"iterations": 10}}'
    trials = {t: {"status": "PENDING", "config": config} for t in ("a", "b", "c", "d")}

    def res(tid, iteration, error=None):
        metrics = {"iteration": iteration, "time_total_s": 3.0 * iteration}
        return SimpleNamespace(config={"trial": {"trial_id": tid}}, metrics=metrics, error=error)

    never = SimpleNamespace(config=None, metrics=None, error=None)  # what Ctrl+C leaves of one
    record_results([res("a", 10), res("b", 4), res("c", 2, RuntimeError("boom")), never], trials)
    assert [trials[t]["status"] for t in "abcd"] == [
        "TERMINATED",
        "INTERRUPTED",
        "ERROR",
        "PENDING",
    ]
    assert trials["b"]["iteration"] == 4 and "boom" in trials["c"]["error"]
    assert trials["a"]["train_time_s"] == 30.0 and "train_time_s" not in trials["d"]


@pytest.fixture
def stale_cluster_file():
    """What a head that died leaves behind: /tmp/ray/ray_current_cluster naming a dead address."""
    path = Path("/tmp/ray/ray_current_cluster")
    saved = path.read_bytes() if path.exists() else None
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("127.0.0.1:9")
    yield path
    if saved is None:
        path.unlink(missing_ok=True)
    else:
        path.write_bytes(saved)


def test_grid_values_of_mixed_types_run_and_read_back(tmp_path):
    # one key holding a string and a list (a literal-or-tuple field), a tuple field, mixed
    # int/float scalars: trials.parquet and metrics/ hold them in one column type each
    from uavbs.config import expand_grid, load_experiment
    from uavbs.system.experiment import trial_records
    from uavbs.system.results import TrialWriter, write_trials

    cfg = tmp_path / "mixed.yaml"
    grid = (
        "  env.start: [random, [0, 0, 100]]\n  trpo.hidden_sizes: [[8], [8, 8]]\n"
        "  trpo.max_kl: [0.01, 1]\n"
    )
    cfg.write_text(tiny_experiment("mixed", 1, grid=grid))
    exp = load_experiment(cfg)
    trials, configs = trial_records(exp, expand_grid(exp, str(cfg)), str(tmp_path), {})
    write_trials(str(tmp_path), "mixed", trials)
    for c in configs:
        w = TrialWriter(str(tmp_path), "mixed", c["trial_id"], c["columns"])
        w.add_row({"iteration": 1, "reward": 1.0})
        w.flush()
    t = pd.read_parquet(tmp_path / "mixed" / "trials.parquet")
    m = pd.read_parquet(tmp_path / "mixed" / "metrics")
    for frame in (t, m):
        assert len(frame) == 8
        assert set(frame["env.start"]) == {"random", "[0.0, 0.0, 100.0]"}  # canonical text
        assert sorted({tuple(v) for v in frame["trpo.hidden_sizes"]}) == [(8,), (8, 8)]  # typed
        assert set(frame["trpo.max_kl"]) == {0.01, 1.0}


def test_resume_compares_configs_as_validated_fields_not_as_text(tmp_path):
    # a config.yaml written by an older uavbs (without a field added since, at its default) is the
    # same experiment; a changed value is refused, naming the field
    import yaml

    from uavbs.config import ConfigError, load_experiment
    from uavbs.system.experiment import _check_resume

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(tiny_experiment("tiny", 3, grid=GRID))
    exp = load_experiment(cfg)
    (tmp_path / "res" / "tiny" / "tune").mkdir(parents=True)
    old = exp.model_dump(mode="json")
    del old["env"]["shaping_weight"]  # a field this uavbs has and the older one did not
    (tmp_path / "res" / "tiny" / "config.yaml").write_text(yaml.safe_dump(old))
    _check_resume(exp, str(cfg), str(tmp_path / "res"), exists=True, resume=True)  # accepted
    old["trpo"]["max_kl"] = 0.05
    (tmp_path / "res" / "tiny" / "config.yaml").write_text(yaml.safe_dump(old))
    with pytest.raises(ConfigError, match=r"differs .* in trpo\.max_kl"):
        _check_resume(exp, str(cfg), str(tmp_path / "res"), exists=True, resume=True)
    (tmp_path / "res" / "tiny" / "config.yaml").write_text("name: tiny\nenv: {warp: 9}\n")
    with pytest.raises(ConfigError, match="cannot read the config"):
        _check_resume(exp, str(cfg), str(tmp_path / "res"), exists=True, resume=True)


def test_prune_checkpoints_keeps_the_newest_and_nothing_else(tmp_path):
    trial_dir = tmp_path / "exp" / "tune" / "t000"
    for i in (3, 1, 12, 7):
        (trial_dir / f"checkpoint_{i:06d}").mkdir(parents=True)
    (trial_dir / "checkpoint_000000.json").write_text("{}")  # not a checkpoint folder
    (trial_dir / "params.json").write_text("{}")
    deleted = prune_checkpoints(str(tmp_path), "exp", "t000", keep=2)
    assert deleted == ["checkpoint_000001", "checkpoint_000003"]
    assert sorted(p.name for p in trial_dir.iterdir()) == [
        "checkpoint_000000.json",
        "checkpoint_000007",
        "checkpoint_000012",
        "params.json",
    ]
    assert prune_checkpoints(str(tmp_path), "exp", "t000", keep=2) == []
    assert prune_checkpoints(str(tmp_path), "exp", "missing", keep=2) == []


def test_progress_eta_is_the_median_of_recent_iterations_not_the_last(capsys, monkeypatch):
    from types import SimpleNamespace

    import uavbs.system.progress as progress
    from uavbs.config import ExperimentConfig

    monkeypatch.setattr(progress, "PROGRESS_EVERY_S", 0.0)
    log = progress.ProgressLog(ExperimentConfig(name="x"), "unused", {"t0": {}})
    trial = SimpleNamespace(config={"trial": {"trial_id": "t0"}})
    seconds = [1.0] * 10 + [600.0]  # ten ordinary iterations, then one after a pause
    for it, s in enumerate(seconds, 1):
        result = {"iteration": it, "iterations_total": 71, "time_iteration": s}
        log.on_trial_result(it, [], trial, result)
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert "iteration 11/71" in last and "ETA 1.0 min" in last  # 60 iterations × 1 s


def test_progress_shows_the_episode_return_for_an_env_without_delta_r():
    from uavbs.system.progress import progress_numbers

    assert progress_numbers({"delta_r": 0.4567, "reward": 12.0}) == "delta_r=0.457 reward=12.000"
    hopper = {"delta_r": float("nan"), "reward": 3.0, "episode_return": 812.34}
    assert progress_numbers(hopper) == "episode_return=812.3"


def test_train_outcome_of_records_read_back_from_parquet(capsys):
    # a resumed run's records come from trials.parquet, where a missing error reads back as None:
    # Ctrl+C on a resumed grid printed a TypeError instead of the --resume command
    from uavbs.tools.cli import train_outcome

    trials = {
        "t0": {"status": "TERMINATED", "error": None},
        "t1": {"status": "INTERRUPTED", "error": None},
        "t2": {"status": "PENDING", "error": None},
    }
    assert train_outcome(trials, "res/x", "x.yaml", "res") == 130
    err = capsys.readouterr().err
    assert "not finished: t1 (INTERRUPTED)" in err and "--storage res --resume" in err
    # the --set overrides belong to the config a resume must repeat, quoted for the shell
    assert train_outcome(trials, "res/x", "x.yaml", "res", ["grid.seed=[1, 2]"]) == 130
    err = capsys.readouterr().err
    assert "uavbs train x.yaml --set 'grid.seed=[1, 2]' --storage res --resume" in err
    trials["t2"] = {"status": "ERROR", "error": "boom"}
    assert train_outcome(trials, "res/x", "x.yaml", "res") == 1


def test_grid_order_runs_the_lowest_waiting_grid_index_first():
    # after a restore Tune lists the trials newest result first; the grid's order must still hold
    from types import SimpleNamespace

    from ray.tune.experiment import Trial

    from uavbs.system.progress import GridOrder

    def trial(index: int, status: str) -> SimpleNamespace:
        return SimpleNamespace(status=status, config={"trial": {"trial_id": f"t{index:03d}_x=1"}})

    listed = [
        trial(5, Trial.PENDING),
        trial(4, Trial.PENDING),
        trial(0, Trial.TERMINATED),
        trial(3, Trial.PAUSED),
        trial(2, Trial.PENDING),
        trial(1, Trial.RUNNING),
        trial(1000, Trial.PENDING),
    ]
    controller = SimpleNamespace(get_trials=lambda: listed)
    order = []
    while (chosen := GridOrder().choose_trial_to_run(controller)) is not None:
        order.append(chosen.config["trial"]["trial_id"][:5])
        chosen.status = Trial.RUNNING
    assert order == ["t002_", "t004_", "t005_", "t1000", "t003_"]  # pending first, then paused
