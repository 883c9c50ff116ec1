"""cluster/start-head.sh and start-node.sh around `ray start`, with a stand-in `ray` on PATH
that does what each test plans (no Ray is started): a raylet that misses Ray's 30 s to register
is cleared and started once more; any other failure is not retried."""

import os
import signal
import subprocess
from pathlib import Path

import pytest

CLUSTER = Path(__file__).resolve().parents[2] / "cluster"

# the Nth call of `ray start` does the Nth word of $PLAN: "timeout" leaves a GCS behind and fails
# as Ray does when a raylet misses its registration, "other" fails otherwise, "ok" starts a GCS
# and a raylet (processes named as Ray's, sleeping) and succeeds
FAKE_RAY = r"""#!/usr/bin/env bash
n=$(( $(cat "$CALLS" 2>/dev/null || echo 0) + 1 )); echo "$n" > "$CALLS"
while [ $# -gt 0 ]; do [ "$1" = --temp-dir ] && temp=$2; shift; done
read -r -a plan <<< "$PLAN"
run() { (exec -a "$1" sleep 300) & }
case "${plan[$((n - 1))]}" in
  timeout) run "gcs_server --log_dir=$temp/attempt$n/"
           echo "Exception: The current node timed out during startup. This could happen ..." >&2
           exit 1 ;;
  other) echo "ConnectionError: the GCS could not be reached" >&2; exit 1 ;;
  ok) run "gcs_server --log_dir=$temp/attempt$n/"
      run "raylet --raylet_socket_name=$temp/attempt$n/raylet"
      echo "Ray runtime started." ;;
esac
"""


def _pids(pattern: str) -> list[int]:
    r = subprocess.run(["pgrep", "-f", "--", pattern], capture_output=True, text=True)
    return [int(p) for p in r.stdout.split()]


@pytest.fixture
def cluster_dir(tmp_path):
    """A cluster dir with a token, a stand-in `ray` first on PATH, and every process it started
    killed afterwards."""
    bin_dir, cdir = tmp_path / "bin", tmp_path / "c"
    bin_dir.mkdir()
    cdir.mkdir(mode=0o700)
    (cdir / "auth_token").write_text("0" * 64 + "\n")
    (bin_dir / "ray").write_text(FAKE_RAY)
    (bin_dir / "ray").chmod(0o755)
    env = {
        **os.environ,
        "PATH": f"{bin_dir}:{os.environ['PATH']}",
        "UAVBS_CLUSTER_DIR": str(cdir),
        "CALLS": str(tmp_path / "calls"),
        "RAY_HEAD_IP": "127.0.0.1",
    }
    yield cdir, env, tmp_path / "calls"
    for pid in _pids(f"{cdir}/"):
        os.kill(pid, signal.SIGKILL)


def _run(script: str, env: dict, plan: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(CLUSTER / script)],
        env={**env, "PLAN": plan},
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.parametrize(
    ("script", "temp", "role", "pattern"),
    [
        ("start-head.sh", "ray", "head", "gcs_server --log_dir="),
        ("start-node.sh", "node-ray", "node", "raylet --raylet_socket_name="),
    ],
)
def test_a_raylet_that_misses_its_registration_is_cleared_and_started_once_more(
    cluster_dir, script, temp, role, pattern
):
    cdir, env, calls = cluster_dir
    r = _run(script, env, "timeout ok")
    assert r.returncode == 0, r.stdout + r.stderr
    assert calls.read_text().strip() == "2"
    assert "timed out during startup" in r.stderr and "starting once more" in r.stderr
    assert "Ray runtime started." in r.stdout
    assert _pids(f"{cdir}/{temp}/attempt1/") == []  # what the failed attempt left is gone
    (started,) = _pids(f"{pattern}{cdir}/{temp}/attempt2/")
    assert (cdir / f"{role}.pgid").read_text().strip() == str(os.getpgid(started))


@pytest.mark.parametrize("plan", ["other ok", "timeout timeout ok"])
def test_another_failure_or_a_second_timeout_is_not_retried(cluster_dir, plan):
    cdir, env, calls = cluster_dir
    r = _run("start-head.sh", env, plan)
    assert r.returncode != 0
    assert calls.read_text().strip() == str(len(plan.split()) - 1)
    assert not (cdir / "head.pgid").exists()
    assert "Ray runtime started." not in r.stdout
