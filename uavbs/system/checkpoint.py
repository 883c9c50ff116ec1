"""Trial checkpoints: written atomically, read with `torch.load(weights_only=True)`.

A checkpoint is one file `checkpoint_<iteration>.pt` holding tensors and plain values
only (nets, optimiser, RNG states, env streams, counters). It is written to a temporary
name in the same folder and renamed, so a crash never leaves a half checkpoint, and the
previous one stays until the new one is complete.

torch is imported where a file is written or read: the jobs commands (`uavbs status`, `logs`,
`submit`) import this module for `CheckpointError` and need no torch.
"""

from __future__ import annotations

import os
import re
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pyarrow.fs as pafs

from uavbs.system.results import atomic_path, read_bytes

CHECKPOINT_FILE = re.compile(r"^checkpoint_(\d{6})\.pt$")
# Checkpoints a trial keeps, the newest: in a checkpoint folder (`save_checkpoint`) and among
# its Tune checkpoint folders (`trainable.prune_checkpoints`; Tune's own pruning is off: restored
# from a throttled, so stale, experiment state it deletes paths already gone and logs an ERROR on
# every resume)
CHECKPOINTS_KEPT = 3


class CheckpointError(ValueError):
    """A checkpoint that cannot be used, phrased with its path."""


def save_checkpoint(directory: str | os.PathLike, iteration: int, state: dict[str, Any]) -> str:
    import torch

    d = Path(directory)
    final = d / f"checkpoint_{iteration:06d}.pt"
    with atomic_path(final) as tmp, open(tmp, "wb") as f:
        torch.save(state, f)
        f.flush()
        os.fsync(f.fileno())
    for old in list_checkpoints(d)[:-CHECKPOINTS_KEPT]:
        old.unlink(missing_ok=True)
    return str(final)


def list_checkpoints(directory: str | os.PathLike) -> list[Path]:
    d = Path(directory)
    if not d.is_dir():
        return []
    return sorted(p for p in d.iterdir() if CHECKPOINT_FILE.match(p.name))


def latest_checkpoint(directory: str | os.PathLike) -> str | None:
    found = list_checkpoints(directory)
    return str(found[-1]) if found else None


def _read(p: Path) -> Any:
    import torch

    if not p.is_file():
        raise CheckpointError(f"{p}: no such checkpoint file")
    try:
        with warnings.catch_warnings():  # torch's notes on a foreign pickle come before our error
            warnings.simplefilter("ignore", UserWarning)
            return torch.load(p, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several kinds for a truncated or foreign file
        raise CheckpointError(f"{p}: not a readable uavbs checkpoint ({_reason(err)})") from None


def _reason(err: Exception) -> str:
    """One line of why `torch.load` failed: the weights-only unpickler's own verdict (e.g.
    "Unsupported global: …"), without torch's advice to allow-list what the file holds."""
    text = str(err)
    _, marker, detail = text.partition("WeightsUnpickler error:")
    lines = [ln.strip() for ln in (detail if marker else text).splitlines() if ln.strip()]
    first = lines[0].split(" Please ")[0] if lines else "no message"
    return f"{type(err).__name__}: {first}"


def _check(p: Path, state: Any, expect_workers: int | None = None) -> dict[str, Any]:
    missing = {"iteration", "env_steps", "learner", "workers", "config"} - set(
        state if isinstance(state, dict) else {}
    )
    if missing:
        raise CheckpointError(f"{p}: malformed checkpoint, missing {sorted(missing)}")
    if expect_workers is not None and len(state["workers"]) != expect_workers:
        raise CheckpointError(
            f"{p}: holds {len(state['workers'])} workers' state but the config asks for {expect_workers} "
            "(rollout.num_workers must match the checkpointed run)"
        )
    return state


def load_checkpoint(path: str | os.PathLike, expect_workers: int | None = None) -> dict[str, Any]:
    p = Path(path)
    return _check(p, _read(p), expect_workers)


def load_stored_checkpoint(
    fs: pafs.FileSystem, path: str, load: Callable[[Path], dict[str, Any]] | None = None
) -> dict[str, Any]:
    """`load_checkpoint` (or `load`, e.g. `load_policy`) of a file in storage, a local folder or a
    bucket (fetched to a temporary file first); its errors name `path`."""
    load = load or load_checkpoint
    if isinstance(fs, pafs.LocalFileSystem):
        return load(Path(path))
    with tempfile.TemporaryDirectory(prefix="uavbs-checkpoint-") as tmp:
        local = Path(tmp) / Path(path).name
        local.write_bytes(read_bytes(fs, path))
        try:
            return load(local)
        except CheckpointError as err:
            raise CheckpointError(f"{path}: {str(err).removeprefix(f'{local}: ')}") from None


POLICY_KEYS = ("iteration", "env_steps", "config", "policy")


def save_policy(path: str | os.PathLike, state: dict[str, Any]) -> None:
    """A trained policy alone (what `uavbs export` keeps): a full checkpoint's (or an exported
    policy's) iteration, env steps, trial config and policy weights, written atomically (~0.5 MB
    for the paper's nets)."""
    import torch

    with atomic_path(path) as tmp:
        torch.save(_policy_of(state), tmp)


def load_policy(path: str | os.PathLike) -> dict[str, Any]:
    """{iteration, env_steps, config, policy} of a trial checkpoint or of an exported policy."""
    p = Path(path)
    state = _read(p)
    if isinstance(state, dict) and set(POLICY_KEYS) <= set(state):
        return state
    return _policy_of(_check(p, state))


def _policy_of(state: dict[str, Any]) -> dict[str, Any]:
    """The policy-only form of a full checkpoint, or of an exported policy (itself)."""
    weights = state["policy"] if set(POLICY_KEYS) <= set(state) else state["learner"]["policy"]
    policy = {k: state[k] for k in POLICY_KEYS[:-1]} | {"policy": weights}
    return policy | {"belief_profile": state.get("belief_profile", "")}
