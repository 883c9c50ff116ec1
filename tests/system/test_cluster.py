"""Ray clusters on loopback with token auth: a `ray start --head` for submit, status, logs and
fetch, and refusal without the token; a two-node cluster on which a trial's workers use both
nodes and one node is lost; a node started by the launcher configs' own command lost mid-grid;
a head from cluster/start-head.sh lost and replaced, and the new one stopped by stop-head.sh."""

import contextlib
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import pandas as pd
import pytest
from helpers import free_ports, stored_files, tiny_experiment, tiny_trial

pytestmark = pytest.mark.ray
# the tests that share the module's head run on one xdist worker (`--dist loadgroup`)
ON_HEAD = pytest.mark.xdist_group("head")

BIN = Path(sys.executable).parent
TINY = tiny_experiment("tinyjob", 3, eval_every=0)
ENDED = ("SUCCEEDED", "FAILED", "STOPPED")  # the Jobs API's final states


def _base_env():
    env = {k: v for k, v in os.environ.items() if not k.startswith(("RAY_", "AWS_"))}
    env["PATH"] = f"{BIN}:{env.get('PATH', '')}"
    return env


@pytest.fixture(scope="module")
def head():
    """Our own head: its own temp dir, ports and token; stopped by killing only its process group."""
    tmp = Path(tempfile.mkdtemp(prefix="uh", dir="/tmp"))  # short: Ray's unix sockets live here
    token = tmp / "auth_token"
    token.write_text(secrets.token_hex(32))
    gcs, dash, node, obj, agent_http, agent_grpc, metrics, rtenv, client = free_ports(9)
    # worker ports below Linux's ephemeral range (32768+), where free_ports' ports lie, and apart
    # from Ray's defaults (10002-19999) and the second head of the stop-head test (26000+)
    lo = 20000 + secrets.randbelow(5000)
    hi = lo + 200
    env = {**_base_env(), "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token)}
    env["TMPDIR"] = str(tmp)  # what a killed head's processes leave in the temp dir goes with it
    cmd = [
        str(BIN / "ray"),
        "start",
        "--head",
        "--block",
        "--node-ip-address",
        "127.0.0.1",
        "--port",
        str(gcs),
        "--num-cpus",
        "2",
        "--dashboard-host",
        "127.0.0.1",
        "--dashboard-port",
        str(dash),
        "--node-manager-port",
        str(node),
        "--object-manager-port",
        str(obj),
        "--dashboard-agent-listen-port",
        str(agent_http),
        "--dashboard-agent-grpc-port",
        str(agent_grpc),
        "--metrics-export-port",
        str(metrics),
        "--runtime-env-agent-port",
        str(rtenv),
        "--ray-client-server-port",
        str(client),
        "--min-worker-port",
        str(lo),
        "--max-worker-port",
        str(hi),
        "--temp-dir",
        str(tmp / "ray"),
        "--disable-usage-stats",
    ]
    log = open(tmp / "head.log", "w")  # noqa: SIM115
    proc = subprocess.Popen(
        cmd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )
    address = f"http://127.0.0.1:{dash}"
    client_env = {**env, "RAY_JOBS_ADDRESS": address}
    if not _jobs_api_up(client_env):  # the jobs API answers once the dashboard is up
        raise RuntimeError("ray head did not come up:\n" + (tmp / "head.log").read_text()[-3000:])
    yield {"address": address, "env": client_env, "tmp": tmp}
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=5)  # `ray start --block` often outwaits SIGTERM: the SIGKILL below
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    subprocess.run(
        ["pkill", "-9", "-f", str(tmp / "ray")], check=False
    )  # stragglers of *this* head only
    log.close()
    shutil.rmtree(tmp, ignore_errors=True)


def _uavbs(args, env, timeout=120):
    return subprocess.run(
        [str(BIN / "uavbs"), *args], env=env, capture_output=True, text=True, timeout=timeout
    )


def _jobs_api(env: dict, path: str) -> dict | None:
    """GET `path` from the Jobs API of `env`'s head with `env`'s token, in this process (a
    `uavbs status` per poll would start a Python with Ray every time, on the CPUs the job runs
    on); None if the head does not answer. A refused token fails the test at once."""
    token = Path(env["RAY_AUTH_TOKEN_PATH"]).read_text().strip()
    request = urllib.request.Request(
        env["RAY_JOBS_ADDRESS"] + path, headers={"authorization": f"Bearer {token}"}
    )
    try:
        with urllib.request.urlopen(request, timeout=10) as answer:
            return json.load(answer)
    except urllib.error.HTTPError as err:
        assert err.code not in (401, 403), f"the Jobs API refused the token: HTTP {err.code}"
        return None
    except (OSError, ValueError):  # not up yet, or gone
        return None


def _jobs_api_up(env: dict, timeout: float = 120) -> bool:
    """Whether `env`'s head answers its Jobs API within `timeout` s (the dashboard comes up a
    little after `ray start` returns)."""
    deadline = time.time() + timeout
    while _jobs_api(env, "/api/version") is None:
        if time.time() > deadline:
            return False
        time.sleep(0.5)
    return True


def _wait_for(job: str, env: dict, timeout: float = 400) -> tuple[str, str]:
    """(`uavbs status JOB`, `uavbs logs JOB`) once the job has ended, or at the timeout."""
    deadline = time.time() + timeout
    while (
        time.time() < deadline
        and (_jobs_api(env, f"/api/jobs/{job}") or {}).get("status") not in ENDED
    ):
        time.sleep(1)
    return _uavbs(["status", job], env).stdout, _uavbs(["logs", job], env).stdout


@ON_HEAD
def test_submit_status_logs_and_fetch(head, tmp_path):
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(TINY)
    storage = tmp_path / "storage"
    sub = _uavbs(["submit", str(cfg), "--storage", str(storage)], head["env"])
    assert sub.returncode == 0, sub.stderr
    job = sub.stdout.strip().splitlines()[-1]
    status, logs = _wait_for(job, head["env"])
    assert "SUCCEEDED" in status, status + logs[-3000:]
    assert "2/2 trials finished" in logs
    local = tmp_path / "local"
    fetched = _uavbs(
        ["fetch", "tinyjob", "--to", str(local), "--storage", str(storage)], head["env"]
    )
    assert fetched.returncode == 0, fetched.stderr
    m = pd.read_parquet(local / "tinyjob" / "metrics")
    assert len(m) == 2 * 3 and set(m["env.radio"]) == {"high-rise", "suburban"}
    assert {"trial_id", "iteration", "reward", "delta_r"} <= set(m.columns)
    assert not (local / "tinyjob" / "tune").exists()  # Tune's state stays on the cluster
    listing = _uavbs(["status"], head["env"]).stdout
    assert job in listing


@ON_HEAD
def test_logs_follow_ends_with_the_jobs_outcome(head, tmp_path):
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(TINY)
    # storage the head cannot write: the job fails on the cluster, after submit's local checks
    sub = _uavbs(["submit", str(cfg), "--storage", "/proc/uavbs-nowhere"], head["env"])
    assert sub.returncode == 0, sub.stderr
    job = sub.stdout.strip().splitlines()[-1]
    follow = _uavbs(["logs", job, "--follow"], head["env"], timeout=300)
    assert follow.returncode == 1, follow.stdout[-2000:] + follow.stderr
    assert f"{job}: FAILED" in follow.stderr


def _one_clear_line(r, *words):
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr and "bug in Ray" not in r.stderr
    for w in words:
        assert w in lines[0], lines[0]


@ON_HEAD
def test_client_commands_without_the_token_say_what_to_source(head, tmp_path):
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(TINY)
    home, temp = tmp_path / "home", tmp_path / "temp"  # no ~/.ray/auth_token either
    home.mkdir()
    temp.mkdir()
    env = {
        **_base_env(),
        "HOME": str(home),
        "RAY_JOBS_ADDRESS": head["address"],
        "TMPDIR": str(temp),
    }
    for args in (
        ["submit", str(cfg)],
        ["status"],
        ["logs", "raysubmit_x"],
        ["stop", "raysubmit_x"],
    ):
        _one_clear_line(_uavbs(args, env), "needs an auth token", "source", "client.env")
    wrong = {**env, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    _one_clear_line(
        _uavbs(["submit", str(cfg)], wrong), "refused this shell's auth token", "client.env"
    )
    (dead,) = free_ports(1)
    nowhere = {**env, "RAY_JOBS_ADDRESS": f"http://127.0.0.1:{dead}"}
    _one_clear_line(_uavbs(["status"], nowhere), "cannot reach the Ray Jobs API")
    assert not list(temp.iterdir())  # a refused submit leaves no job folder behind


@ON_HEAD
def test_a_token_where_ray_start_keeps_it_is_found_without_any_setting(head, tmp_path):
    # `ray start --head` keeps its generated token in ~/.ray/auth_token and sets nothing in the
    # user's shell: the jobs commands must find it there, as Ray's own clients do
    home = tmp_path / "home"
    (home / ".ray").mkdir(parents=True)
    (home / ".ray" / "auth_token").write_text(Path(head["env"]["RAY_AUTH_TOKEN_PATH"]).read_text())
    env = {**_base_env(), "HOME": str(home), "RAY_JOBS_ADDRESS": head["address"]}
    r = _uavbs(["status"], env)
    assert r.returncode == 0, r.stderr


REPO = Path(__file__).resolve().parents[2]


def _script_head(cdir: Path, ports: list[int], worker_ports: int) -> tuple[dict, dict, list[str]]:
    """(the environment of cluster/start-head.sh and stop-head.sh, a client's environment, the
    extra `ray start` flags) for a head kept in `cdir` on its own ports."""
    flags = [
        f"--node-manager-port={ports[2]}",
        f"--object-manager-port={ports[3]}",
        f"--dashboard-agent-listen-port={ports[4]}",
        f"--dashboard-agent-grpc-port={ports[5]}",
        f"--metrics-export-port={ports[6]}",
        f"--runtime-env-agent-port={ports[7]}",
        f"--ray-client-server-port={ports[8]}",
        f"--min-worker-port={worker_ports}",
        f"--max-worker-port={worker_ports + 200}",
    ]
    env = {
        **_base_env(),
        "UAVBS_CLUSTER_DIR": str(cdir),
        "TMPDIR": str(cdir),  # removed with cdir: nothing of a killed head stays in /tmp
        "RAY_PORT": str(ports[0]),
        "DASHBOARD_PORT": str(ports[1]),
    }
    client = {
        **_base_env(),
        "RAY_AUTH_MODE": "token",
        "RAY_AUTH_TOKEN_PATH": str(cdir / "auth_token"),
        "RAY_JOBS_ADDRESS": f"http://127.0.0.1:{ports[1]}",
    }
    return env, client, flags


def _script(name: str, env: dict, *flags: str) -> None:
    r = subprocess.run(
        ["bash", str(REPO / "cluster" / name), *flags],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,  # start-head.sh may start Ray twice (tests/system/test_cluster_scripts.py)
    )
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.long
@ON_HEAD
def test_a_lost_head_leaves_the_results_in_s3_a_new_head_resumes_the_grid_and_stop_head_stops_it(
    s3, head, tmp_path
):
    # long enough to be cut short by the head's loss at the first checkpoint (iteration 10);
    # few checkpoints, since each is a write to the bucket
    iters, every = 40, 10
    cdir = Path(tempfile.mkdtemp(prefix="uc", dir="/tmp"))
    cfg = tmp_path / "headloss.yaml"
    cfg.write_text(
        tiny_experiment(
            "headloss", iters, eval_every=every, grid="  seed: [0]\n", checkpoint_every=every
        )
    )
    storage = f"s3://{s3.bucket}/headloss"
    tune = f"{s3.bucket}/headloss/headloss/tune"
    local = tmp_path / "local"
    try:
        env, client, flags = _script_head(cdir, free_ports(9), 26000 + secrets.randbelow(5000))
        _script("start-head.sh", env, *flags)
        client = {**client, **s3.env}
        sub = _uavbs(["submit", str(cfg), "--storage", storage], client)
        assert sub.returncode == 0, sub.stderr
        # the head has no AWS variable: the job reaches the bucket with the shell's, which it names
        assert (
            "AWS_ACCESS_KEY_ID" in sub.stderr and s3.env["AWS_SECRET_ACCESS_KEY"] not in sub.stderr
        )
        job = sub.stdout.strip().splitlines()[-1]
        deadline = time.time() + 300
        while time.time() < deadline and not _checkpoints(s3.fs, tune):
            time.sleep(0.5)
        assert _checkpoints(s3.fs, tune), "no checkpoint in the bucket in 300 s"
        _kill_head(cdir)  # the head's machine is gone, with its job and trials
        # what a user sees: the jobs commands say the head is unreachable, in one line ...
        for args in (["status"], ["status", job], ["logs", job]):
            _one_clear_line(_uavbs(args, client), "cannot reach the Ray Jobs API")
        # ... and the results so far are in the bucket, without any head
        fetched = _uavbs(["fetch", "headloss", "--storage", storage, "--to", str(local)], client)
        assert fetched.returncode == 0, fetched.stderr
        before = pd.read_parquet(local / "headloss" / "metrics")
        assert 0 < len(before) < iters, len(before)
        # a new head (new ports, the same token) resumes the grid from the bucket
        env, client, flags = _script_head(cdir, free_ports(9), 26000 + secrets.randbelow(5000))
        _script("start-head.sh", env, *flags)
        client = {**client, **s3.env}
        sub = _uavbs(["submit", str(cfg), "--storage", storage, "--resume"], client)
        assert sub.returncode == 0, sub.stderr
        status, logs = _wait_for(sub.stdout.strip().splitlines()[-1], client)
        assert "SUCCEEDED" in status, status + logs[-3000:]
        assert "1/1 trials finished" in logs
        fetched = _uavbs(["fetch", "headloss", "--storage", storage, "--to", str(local)], client)
        assert fetched.returncode == 0, fetched.stderr
        m = pd.read_parquet(local / "headloss" / "metrics")
        assert sorted(m.iteration) == list(range(1, iters + 1))  # none lost, none twice
        trials = pd.read_parquet(local / "headloss" / "trials.parquet")
        assert trials.status.tolist() == ["TERMINATED"]
        files = stored_files(s3.fs, f"{s3.bucket}/headloss/headloss")
        for part in ("config.yaml", "trials.parquet", "metrics/", "trajectories/", "checkpoint_"):
            assert any(part in f for f in files), (part, files)
        ours = [f for f in files if not f.startswith("tune/")]  # Tune keeps hidden markers
        assert not any(f.endswith(".tmp") or "/." in f or f.startswith(".") for f in ours), ours
        # the fetched folder is a whole experiment: it reports without the bucket
        report = _uavbs(
            [
                *("report", str(local / "headloss"), "--out", str(tmp_path / "rep")),
                *("--oracle-draws", "1", "--reference-episodes", "1"),
            ],
            _base_env(),
        )
        assert report.returncode == 0, report.stderr[-3000:]
        assert (tmp_path / "rep" / "summary.md").is_file()
        # cluster/stop-head.sh stops the head it started, and no other head on the machine
        _script("stop-head.sh", env)
        assert "cannot reach" in _uavbs(["status"], client).stderr
        assert _uavbs(["status"], head["env"]).returncode == 0
    finally:
        _kill_head(cdir)
        shutil.rmtree(cdir, ignore_errors=True)


def _kill_head(cdir: Path, role: str = "head") -> None:
    """SIGKILL the head (or node) that cluster/start-head.sh (start-node.sh) started from `cdir`,
    as a lost machine."""
    pgid = cdir / f"{role}.pgid"
    if pgid.exists():
        with contextlib.suppress(ProcessLookupError):
            os.killpg(int(pgid.read_text()), signal.SIGKILL)
        pgid.unlink()
    temp = cdir / ("ray" if role == "head" else "node-ray")
    subprocess.run(["pkill", "-9", "-f", f"{temp}/"], check=False)


def _checkpoints(fs, path: str) -> list[str]:
    return [f for f in stored_files(fs, path) if "checkpoint_" in f]


# A lost node is declared dead after 3 failed health checks 1 s apart, not Ray's 5 of 3 s: the
# tests wait for Ray's verdict, and nothing else they check depends on how long it takes.
FAST_HEALTH_CHECKS = {"health_check_period_ms": 1000, "health_check_failure_threshold": 3}


@contextlib.contextmanager
def _cluster(head_cpus: int, nodes: int):
    """A `ray.cluster_utils.Cluster` of a head and `nodes` 1-CPU nodes, this process its driver."""
    import ray
    from ray.cluster_utils import Cluster

    cluster = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": head_cpus, "_system_config": FAST_HEALTH_CHECKS},
    )
    added = [cluster.add_node(num_cpus=1) for _ in range(nodes)]
    cluster.wait_for_nodes()
    ray.init(address=cluster.address)
    try:
        yield cluster, added
    finally:
        ray.shutdown()
        cluster.shutdown()


def _two_worker_trial(iterations: int):
    """A tiny trial of two 0.6-CPU workers and a 0.3-CPU learner: one worker per 1-CPU node."""
    return tiny_trial(
        iterations,
        workers=2,
        env={"max_steps": 20},
        rollout={"worker_cpus": 0.6, "learner_cpus": 0.3},
        trpo={"hidden_sizes": [16, 16], "value_minibatch": 40},
        evaluation={"eval_every": 0, "episodes": 1},
    )


@pytest.mark.long
def test_a_trial_uses_both_nodes_and_a_lost_one_restarts_its_worker_while_the_learner_runs_on():
    import ray

    from uavbs.system.ray_trial import RayTrial

    # a head that runs nothing and two 1-CPU nodes: two workers of 0.6 CPU cannot share a node,
    # so one lands on each, the learner beside one of them; the node with a worker alone is
    # killed, and a replacement node joins
    with _cluster(head_cpus=0, nodes=2) as (cluster, nodes):
        trial = RayTrial(_two_worker_trial(iterations=6))
        try:
            placed = ray.get([s.actor.node_id.remote() for s in trial.slots])
            rows = [trial.step() for _ in range(2)]
            (doomed,) = [n for n in nodes if n.node_id != trial.learner_node]
            (lost,) = [i for i, s in enumerate(trial.slots) if s.node_id == doomed.node_id]
            cluster.remove_node(doomed, allow_graceful=False)
            spare = cluster.add_node(num_cpus=1)
            rows += [trial.step() for _ in range(4)]
        finally:
            trial.shutdown()
    assert [r["iteration"] for r in rows] == list(range(1, 7))
    assert sorted(placed) == sorted(n.node_id for n in nodes)  # a worker on each node
    # every row says where its actors ran; one worker's batches crossed to the learner's node
    assert all(r["worker_nodes"] == ",".join(placed) for r in rows[:2])
    assert len({r["learner_node"] for r in rows}) == 1  # the learner never moved nor restarted
    assert rows[0]["learner_node"] in placed
    assert all(doomed.node_id in r["worker_nodes"] for r in rows[:2])
    assert not any(doomed.node_id in r["worker_nodes"] for r in rows[2:])
    assert all(spare.node_id in r["worker_nodes"] for r in rows[2:])  # the only room left
    assert [r["worker_restarts"] for r in rows] == [0, 0, 1, 1, 1, 1]
    assert f"worker {lost} died" in rows[2]["events"] and "restarted" in rows[2]["events"]
    assert all(r["trpo_accepted"] for r in rows)


def _launcher_commands(kind: str) -> list[str]:
    """The `kind` (head, worker) start commands of cluster/local.yaml, the same in aws.yaml, as a
    machine of the launcher runs them (/opt/uavbs: this checkout), less the leading `ray stop`,
    which would stop every Ray of this user, other tests' included."""
    import yaml

    key = f"{kind}_start_ray_commands"
    local, aws = (
        yaml.safe_load((REPO / "cluster" / n).read_text()) for n in ("local.yaml", "aws.yaml")
    )
    assert local[key] == aws[key]
    assert local[key][0] == "~/uavbs-venv/bin/ray stop"
    return [c.replace("/opt/uavbs", str(REPO)) for c in local[key][1:]]


def _machine(root: Path, name: str, token: str) -> Path:
    """A home as the launcher leaves a machine: the venv at ~/uavbs-venv (this one) and the
    cluster's token in ~/.uavbs-cluster (file_mounts)."""
    home = root / name
    (home / ".uavbs-cluster").mkdir(parents=True)
    (home / ".uavbs-cluster" / "auth_token").write_text(token)
    (home / "uavbs-venv").symlink_to(sys.prefix)
    return home


def _run_line(line: str, env: dict, *flags: str) -> None:
    r = subprocess.run(
        ["bash", "-c", " ".join([line, *flags])],
        env=env,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.long
def test_a_node_joined_by_the_launchers_command_is_lost_mid_grid_and_the_grid_finishes(tmp_path):
    # a head and a node started by cluster/local.yaml's own commands, each in its own home, with
    # 1 CPU each; a trial takes 1 CPU (learner 0.5 + worker 0.5), so the grid's two trials run
    # one on each machine. The node is SIGKILLed (a lost machine) once both trials have a
    # checkpoint in the shared storage: the grid finishes on the head, every row once. Enough
    # iterations that neither trial can finish before both have a checkpoint, even on a loaded
    # machine (else the kill would lose nothing).
    iters = 100
    root = Path(tempfile.mkdtemp(prefix="ul", dir="/tmp"))  # short: Ray's unix sockets live here
    token = secrets.token_hex(32)
    head_home, node_home = _machine(root, "h", token), _machine(root, "n", token)
    cfg = tmp_path / "lost.yaml"
    cfg.write_text(tiny_experiment("lost", iters, eval_every=0, grid="  seed: [0, 1]\n"))
    storage = tmp_path / "res"
    ports, node_ports = free_ports(9), free_ports(6)
    env, client, flags = _script_head(
        head_home / ".uavbs-cluster", ports, 26000 + secrets.randbelow(2000)
    )
    (head_line,) = _launcher_commands("head")
    (node_line,) = _launcher_commands("worker")
    # the launcher writes the autoscaler's config; here no autoscaler runs. On loopback, 1 CPU.
    head_line = head_line.replace(" --autoscaling-config=~/ray_bootstrap_config.yaml", "")
    low = 28500 + secrets.randbelow(2000)
    node_flags = [  # ports two nodes on one machine must not share
        f"--node-manager-port={node_ports[0]}",
        f"--object-manager-port={node_ports[1]}",
        f"--dashboard-agent-listen-port={node_ports[2]}",
        f"--dashboard-agent-grpc-port={node_ports[3]}",
        f"--metrics-export-port={node_ports[4]}",
        f"--runtime-env-agent-port={node_ports[5]}",
        f"--min-worker-port={low}",
        f"--max-worker-port={low + 200}",
    ]
    node_env = {
        **_base_env(),
        "HOME": str(node_home),
        "RAY_HEAD_IP": "127.0.0.1",  # exported by the launcher on every worker machine
        "RAY_PORT": str(ports[0]),
        "NODE_IP": "127.0.0.1",
        "NUM_CPUS": "1",
    }
    try:
        _run_line(
            head_line,
            {**env, "HOME": str(head_home)},
            *flags,
            "--node-ip-address=127.0.0.1",
            "--num-cpus=1",
        )
        _run_line(node_line, node_env, *node_flags)
        assert _jobs_api_up(client, timeout=60), "the head's Jobs API did not answer in 60 s"
        sub = _uavbs(["submit", str(cfg), "--storage", str(storage)], client)
        assert sub.returncode == 0, sub.stderr
        job = sub.stdout.strip().splitlines()[-1]
        tune_dir, deadline = storage / "lost" / "tune", time.time() + 300

        def checkpointed() -> int:  # trials with a checkpoint: both run, one on each machine
            return len({p.parent for p in tune_dir.glob("t0*/checkpoint_*")})

        while time.time() < deadline and checkpointed() < 2:
            time.sleep(0.2)
        assert checkpointed() == 2, "not every trial had a checkpoint within 300 s"
        _kill_head(node_home / ".uavbs-cluster", "node")  # the node's machine is gone
        status, logs = _wait_for(job, client)
        assert "SUCCEEDED" in status, status + logs[-3000:]
    finally:
        _kill_head(node_home / ".uavbs-cluster", "node")
        _kill_head(head_home / ".uavbs-cluster")
        shutil.rmtree(root, ignore_errors=True)
    assert "2/2 trials finished" in logs
    m = pd.read_parquet(storage / "lost" / "metrics")
    counts = m.groupby(["seed", "iteration"]).size()
    assert (counts == 1).all() and len(counts) == 2 * iters  # every row once
    trials = pd.read_parquet(storage / "lost" / "trials.parquet").set_index("seed")
    assert (trials.status == "TERMINATED").all()
    nodes = set(m.learner_node) | {n for w in m.worker_nodes for n in w.split(",")}
    assert len(nodes) == 2, nodes  # both machines ran actors
    last = m[m.iteration == iters]
    (lost,) = nodes - set(last.learner_node) - {n for w in last.worker_nodes for n in w.split(",")}
    # the trials with an actor on the lost node: Tune retried them from their checkpoint (a lost
    # learner) or Ray restarted their workers on the head (a lost worker); the rows say which
    there = (m.learner_node == lost) | m.worker_nodes.str.contains(lost)
    for seed in m[there].seed.unique():
        rows = m[m.seed == seed].sort_values("iteration")
        last_there = rows[there[rows.index]].iteration.max()
        assert last_there < iters and not there[rows[rows.iteration > last_there].index].any()
        retried = trials.loc[seed, "retries"] >= 1
        restarted = rows.events.str.contains("restarted").any()
        assert retried or restarted, (trials.loc[seed], rows.events.tolist())
        if retried:
            assert "from its last checkpoint" in logs
