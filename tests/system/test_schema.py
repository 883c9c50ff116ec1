"""The Arrow record batch of a trajectory: schema and round trip (no Ray)."""

import numpy as np
import pyarrow as pa
import torch

from uavbs.system import schema


def test_record_batch_schema_round_trip():
    rng = np.random.default_rng(0)
    n, od, ad = 12, 5, 3
    cols = {
        schema.OBS: rng.normal(size=(n, od)),
        schema.ACTION: rng.normal(size=(n, ad)),
        schema.NEXT_OBS: rng.normal(size=(n, od)),
        schema.LOG_PROB: rng.normal(size=n),
        schema.REWARD: rng.normal(size=n),
        schema.TERMINATED: rng.random(n) < 0.2,
        schema.TRUNCATED: rng.random(n) < 0.2,
        schema.CUT: rng.random(n) < 0.2,
        schema.ENV_INDEX: np.arange(n) % 4,
        schema.EPISODE_ID: np.arange(n),
        schema.STEP: np.arange(n),
        schema.VERSION: np.zeros(n),
        schema.EPISODE_RETURN: np.full(n, np.nan),
        "delta_r": rng.random(n),
    }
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
