"""The one definition of the trajectory record batch: column names, types and conversions.

A rollout worker returns one `pyarrow.RecordBatch` per iteration with these columns;
the learner turns it into a `trpo.Batch` without copying the float columns.
"""

from __future__ import annotations

import warnings

import numpy as np
import pyarrow as pa
import torch

from uavbs.learn.batch import Batch
from uavbs.sim.env import TELEMETRY_SCALARS

# spec §4 per-step scalars beside the reward column (present for uavbs envs, null otherwise).
TELEMETRY = tuple(name for name in TELEMETRY_SCALARS if name != "reward")

OBS, ACTION, NEXT_OBS = "obs", "action", "next_obs"
LOG_PROB, REWARD = "log_prob", "reward"
TERMINATED, TRUNCATED, CUT = "terminated", "truncated", "cut"
ENV_INDEX, EPISODE_ID, STEP, VERSION = "env_index", "episode_id", "step", "weights_version"
EPISODE_RETURN = (
    "episode_return"  # the finished episode's undiscounted return on its last row, else NaN
)
POLICY_STATE = "policy_state"  # a recurrent policy's state entering the row (only with one)


EVAL_EPISODE, EVAL_RETURN = "episode", "episode_return"
# Evaluation trajectories: one row per step of a deterministic episode.
EVAL_COLUMNS = (EVAL_EPISODE, STEP, REWARD, *TELEMETRY)


def eval_schema() -> pa.Schema:
    return pa.schema(
        [
            pa.field(EVAL_EPISODE, pa.int32()),
            pa.field(STEP, pa.int32()),
            pa.field(REWARD, pa.float32()),
            pa.field(EVAL_RETURN, pa.float32()),
            *(pa.field(n, pa.float32()) for n in TELEMETRY),
        ]
    )


def eval_record_batch(columns: dict[str, np.ndarray]) -> pa.RecordBatch:
    schema = eval_schema()
    return pa.RecordBatch.from_arrays(
        [pa.array(columns[f.name], type=f.type) for f in schema], schema=schema
    )


def trajectory_schema(obs_dim: int, act_dim: int, state_dim: int = 0) -> pa.Schema:
    f4 = pa.float32()
    state = [pa.field(POLICY_STATE, pa.list_(f4, state_dim), nullable=False)] if state_dim else []
    return pa.schema(
        [
            pa.field(OBS, pa.list_(f4, obs_dim), nullable=False),
            pa.field(ACTION, pa.list_(f4, act_dim), nullable=False),
            pa.field(LOG_PROB, f4, nullable=False),
            pa.field(REWARD, f4, nullable=False),
            pa.field(TERMINATED, pa.bool_(), nullable=False),
            pa.field(TRUNCATED, pa.bool_(), nullable=False),
            pa.field(CUT, pa.bool_(), nullable=False),
            pa.field(NEXT_OBS, pa.list_(f4, obs_dim), nullable=False),
            pa.field(ENV_INDEX, pa.int32(), nullable=False),
            pa.field(EPISODE_ID, pa.int64(), nullable=False),
            pa.field(STEP, pa.int32(), nullable=False),
            pa.field(VERSION, pa.int32(), nullable=False),
            pa.field(EPISODE_RETURN, f4, nullable=False),
            *(pa.field(name, f4) for name in TELEMETRY),
            *state,
        ]
    )


def _fixed_list(values: np.ndarray) -> pa.FixedSizeListArray:
    values = np.ascontiguousarray(values, dtype=np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def to_record_batch(
    columns: dict[str, np.ndarray], obs_dim: int, act_dim: int, state_dim: int = 0
) -> pa.RecordBatch:
    """Build the record batch from numpy columns keyed by the names above (telemetry optional)."""
    schema = trajectory_schema(obs_dim, act_dim, state_dim)
    n = len(columns[REWARD])
    arrays = []
    for field in schema:
        if field.name in (OBS, ACTION, NEXT_OBS, POLICY_STATE):
            arrays.append(_fixed_list(columns[field.name]))
        elif field.name in columns:
            arrays.append(pa.array(np.asarray(columns[field.name]), type=field.type))
        else:
            arrays.append(pa.nulls(n, field.type))
    return pa.RecordBatch.from_arrays(arrays, schema=schema)


def _np(col: pa.Array) -> np.ndarray:
    if isinstance(col, pa.FixedSizeListArray):
        flat = col.flatten().to_numpy(zero_copy_only=True)
        return flat.reshape(len(col), col.type.list_size)
    if pa.types.is_boolean(col.type):
        return col.to_numpy(zero_copy_only=False)  # bits -> bytes: bools cannot be zero-copy
    return col.to_numpy(zero_copy_only=True)


def _t(a: np.ndarray) -> torch.Tensor:
    with warnings.catch_warnings():  # Arrow buffers are read-only; torch only reads them here
        warnings.simplefilter("ignore", UserWarning)
        return torch.from_numpy(a)


def to_batch(batches: list[pa.RecordBatch]) -> Batch:
    """Concatenate workers' record batches into one `trpo.Batch` (float columns zero-copy
    when a single batch is given)."""
    table = pa.Table.from_batches(batches).combine_chunks()
    col = {
        name: table.column(name).chunk(0) if table.column(name).num_chunks else table.column(name)
        for name in table.column_names
    }
    ended = _np(col[TERMINATED]) | _np(col[TRUNCATED])
    check_time_order(_np(col[ENV_INDEX]), _np(col[STEP]), ended)
    return Batch(
        obs=_t(_np(col[OBS])),
        actions=_t(_np(col[ACTION])),
        log_probs=_t(_np(col[LOG_PROB])),
        rewards=_t(_np(col[REWARD])),
        terminated=_t(_np(col[TERMINATED])),
        truncated=_t(_np(col[TRUNCATED])),
        cut=_t(_np(col[CUT])),
        next_obs=_t(_np(col[NEXT_OBS])),
        env_ids=_t(_np(col[ENV_INDEX]).astype(np.int64)),
        policy_state=_t(_np(col[POLICY_STATE])) if POLICY_STATE in col else None,
    )


def check_time_order(env_index: np.ndarray, step: np.ndarray, ended: np.ndarray) -> None:
    """GAE and V(s') read each env's rows in time order: per env, every row's step is the previous
    row's + 1, or 0 after a row that ended its episode. A batch laid out otherwise is refused."""
    order = np.argsort(env_index, kind="stable")
    env, s, done = env_index[order], step[order], ended[order]
    same_env = env[1:] == env[:-1]
    in_order = np.where(done[:-1], s[1:] == 0, s[1:] == s[:-1] + 1)
    bad = np.flatnonzero(same_env & ~in_order)
    if bad.size:
        i = bad[0]
        raise ValueError(
            f"trajectory batch: the rows of env {env[i]} are not in time order (step {s[i]} is "
            f"followed by step {s[i + 1]}); GAE needs each env's rows in the order they were stepped"
        )


def _mean(values: np.ndarray) -> float:
    """The mean over the values present: missing telemetry is NaN (or null) and is skipped."""
    present = values[~np.isnan(values)]
    return float(np.mean(present)) if present.size else float("nan")


def env_reward(reward: np.ndarray, shaping: np.ndarray | None) -> np.ndarray:
    """The env's own reward (r1 / r2): the reward learned from, less the shaping term where the
    env reports one (a finite `shaping`; a generic env's is missing or NaN)."""
    if shaping is None:
        return reward
    shaping = np.asarray(shaping)
    return reward - np.where(np.isfinite(shaping), shaping, 0.0).astype(shaping.dtype)


def batch_means(batches: list[pa.RecordBatch]) -> dict[str, float]:
    """spec §4 means over the batch (of the steps that report each quantity), the reward mean and
    the finished episodes' mean return."""
    table = pa.Table.from_batches(batches)
    reward = env_reward(
        table.column(REWARD).to_numpy(), table.column("shaping").to_numpy(zero_copy_only=False)
    )
    out: dict[str, float] = {"reward": float(np.mean(reward))}
    for name in TELEMETRY:
        values = table.column(name).to_numpy(zero_copy_only=False)
        out[name] = _mean(
            np.asarray(values, dtype=np.float64) if values.dtype == object else values
        )
    rets = table.column(EPISODE_RETURN).to_numpy()
    done = rets[~np.isnan(rets)]
    out["episode_return"] = float(done.mean()) if done.size else float("nan")
    out["episodes"] = float(done.size)
    return out
