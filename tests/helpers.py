"""Shared test helpers (on the path by `pythonpath` in pyproject.toml)."""

import os
import socket
import subprocess
import sys

import torch

from uavbs.learn.batch import Batch
from uavbs.learn.nets import gaussian_log_prob


def tiny_experiment(
    name: str,
    iterations: int,
    eval_every: int = 2,
    grid: str = "  env.radio: [high-rise, suburban]\n",
    checkpoint_every: int = 2,
) -> str:
    """A grid small enough for CI: 20-slot episodes, 16-16 nets, 80 samples per iteration."""
    return (
        f"name: {name}\nenv:\n  max_steps: 20\n"
        f"trpo:\n  iterations: {iterations}\n  batch_size: 80\n  hidden_sizes: [16, 16]\n  value_minibatch: 40\n"
        "rollout:\n  num_envs_per_worker: 8\n"
        f"evaluation:\n  eval_every: {eval_every}\n  episodes: 1\n"
        f"checkpoint:\n  checkpoint_every: {checkpoint_every}\n"
        f"grid:\n{grid}"
    )


def tiny_trial(iterations: int, workers: int = 1, **sections: dict):
    """A validated TrialConfig small enough for CI (8 envs per worker, 30-slot episodes, 32-32
    nets, a 160-sample batch); `sections` update its parts, e.g. `rollout={"worker_cpus": 0.6}`."""
    from uavbs.config import TrialConfig

    raw = {
        "seed": 3,
        "env": {"max_steps": 30},
        "rollout": {"num_workers": workers, "num_envs_per_worker": 8},
        "trpo": {
            "iterations": iterations,
            "batch_size": 160,
            "hidden_sizes": [32, 32],
            "value_minibatch": 64,
        },
        "evaluation": {"eval_every": 2, "episodes": 2},
        "checkpoint": {"checkpoint_every": 2},
    }
    for key, part in sections.items():
        raw[key] = raw.get(key, {}) | part
    return TrialConfig.model_validate(raw)


def bandit_batch(policy, n=2000, seed=0):
    """One-step episodes with reward −|a − 0.5|²: the optimum mean is 0.5 in every dim."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 3, generator=g)
    with torch.no_grad():
        mu, ls = policy(obs)
        act = mu + torch.exp(ls) * torch.randn(mu.shape, generator=g)
        logp = gaussian_log_prob(mu, ls, act)
    reward = -((act - 0.5) ** 2).sum(-1)
    ones = torch.ones(n, dtype=torch.bool)
    return Batch(obs, act, logp, reward, ones, ~ones, ~ones, obs, torch.arange(n))


def free_ports(n: int) -> list[int]:
    """n distinct free TCP ports on 127.0.0.1 (all held open until all are chosen)."""
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _cli(args: tuple[str, ...], env: dict | None) -> tuple[list[str], dict]:
    """`python -m uavbs.tools.cli ARGS` on an embedded Ray (RAY_ADDRESS unset), plus `env`."""
    full = {**os.environ, "RAY_ADDRESS": "", "PYTHONUNBUFFERED": "1", **(env or {})}
    return [sys.executable, "-m", "uavbs.tools.cli", *map(str, args)], full


def run_uavbs(
    *args: object, env: dict | None = None, timeout: float = 600, cwd=None
) -> subprocess.CompletedProcess:
    """Run one uavbs command to its end; text stdout and stderr captured."""
    cmd, full = _cli(args, env)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=full, cwd=cwd)


def start_uavbs(*args: object, env: dict | None = None, **popen) -> subprocess.Popen:
    """Start one uavbs command in the background, stdout and stderr merged into one pipe."""
    cmd, full = _cli(args, env)
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=full, **popen
    )


def stored_files(fs, path: str) -> list[str]:
    """The files below `path` on a pyarrow filesystem (e.g. an S3 bucket), relative to it, sorted;
    none if `path` does not exist."""
    import pyarrow.fs as pafs

    if fs.get_file_info(path).type == pafs.FileType.NotFound:
        return []
    return sorted(
        i.path[len(path) + 1 :]
        for i in fs.get_file_info(pafs.FileSelector(path, recursive=True))
        if i.type == pafs.FileType.File
    )
