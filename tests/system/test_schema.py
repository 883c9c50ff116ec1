"""The Arrow record batch of a trajectory: schema and round trip (no Ray)."""

import numpy as np
import pyarrow as pa
import pytest
import torch

from uavbs.system import schema


def _steps(env, ended):
    """Each env's step numbers in time order: +1 per row, 0 after a row that ended an episode."""
    steps, last = np.zeros(len(env), np.int32), {}
    for i, e in enumerate(env):
        steps[i] = 0 if e not in last or ended[last[e]] else steps[last[e]] + 1
        last[e] = i
    return steps


def test_record_batch_schema_round_trip():
    rng = np.random.default_rng(0)
    n, od, ad = 12, 5, 3
    cols = {
        schema.OBS: rng.normal(size=(n, od)),
        schema.ACTION: rng.normal(size=(n, ad)),
        schema.NEXT_OBS: rng.normal(size=(n, od)),
        schema.LOG_PROB: rng.normal(size=n),
        schema.REWARD: rng.normal(size=n),
        schema.TERMINATED: np.zeros(n, bool),
        schema.TRUNCATED: np.zeros(n, bool),
        schema.CUT: rng.random(n) < 0.2,
        schema.ENV_INDEX: np.arange(n) % 4,
        schema.EPISODE_ID: np.arange(n),
        schema.STEP: _steps(np.arange(n) % 4, cols_ended := rng.random(n) < 0.3),
        schema.VERSION: np.zeros(n),
        schema.EPISODE_RETURN: np.full(n, np.nan),
        "delta_r": rng.random(n),
    }
    cols[schema.TRUNCATED] = cols_ended  # steps restart at 0 after these rows
    rb = schema.to_record_batch(cols, od, ad)
    assert rb.schema.equals(schema.trajectory_schema(od, ad))
    sink = pa.BufferOutputStream()  # through Arrow IPC, as Ray's object store carries it
    with pa.ipc.new_stream(sink, rb.schema) as w:
        w.write_batch(rb)
    back = pa.ipc.open_stream(sink.getvalue()).read_next_batch()
    b = schema.to_batch([back])
    torch.testing.assert_close(b.obs, torch.tensor(cols[schema.OBS], dtype=torch.float32))
    torch.testing.assert_close(b.actions, torch.tensor(cols[schema.ACTION], dtype=torch.float32))
    assert b.terminated.tolist() == cols[schema.TERMINATED].tolist()
    assert b.env_ids.tolist() == cols[schema.ENV_INDEX].tolist()
    assert back.column("x").null_count == n  # telemetry absent -> nulls
    assert np.allclose(back.column("delta_r").to_numpy(), cols["delta_r"], atol=1e-7)


def _rows(steps, ended, env=None):
    n = len(steps)
    env = np.zeros(n, np.int32) if env is None else np.asarray(env, np.int32)
    return env, np.asarray(steps, np.int32), np.asarray(ended, bool)


def test_time_order_accepts_episodes_and_refuses_reversed_rows():
    schema.check_time_order(*_rows([3, 4, 5, 0, 1], [0, 0, 1, 0, 0]))  # an episode ends at step 5
    schema.check_time_order(
        *_rows([7, 0, 8, 1], [0, 0, 0, 0], env=[0, 1, 0, 1])
    )  # interleaved envs
    with pytest.raises(ValueError, match="rows of env 0 are not in time order"):
        schema.check_time_order(*_rows([5, 4, 3], [0, 0, 0]))
    with pytest.raises(ValueError, match="step 3 is followed by step 0"):
        schema.check_time_order(*_rows([2, 3, 0], [0, 0, 0]))  # a restart without an episode end


def test_to_batch_refuses_a_batch_whose_rows_are_reversed():
    from uavbs.config import EnvConfig, TRPOConfig
    from uavbs.system.sampler import Sampler

    rb = Sampler("uavbs/UAVBS-v0", EnvConfig(), TRPOConfig(hidden_sizes=(8,)), 2, seed=0).sample(5)
    schema.to_batch([rb])  # as sampled: fine
    with pytest.raises(ValueError, match="not in time order"):
        schema.to_batch([rb.take(pa.array(np.arange(rb.num_rows)[::-1]))])


def test_missing_telemetry_is_nan_and_the_means_skip_it():
    od, ad, n = 2, 1, 6
    cols = {
        schema.OBS: np.zeros((n, od)),
        schema.ACTION: np.zeros((n, ad)),
        schema.NEXT_OBS: np.zeros((n, od)),
        schema.REWARD: np.arange(n, dtype=float),
        "h": np.array([50.0, np.nan, 70.0, np.nan, 90.0, 110.0]),
    }
    means = schema.batch_means([schema.to_record_batch(cols, od, ad)])
    assert means["h"] == pytest.approx(80.0)
    assert np.isnan(means["x"])  # never reported
