"""Per-env random streams: distributions, seeding, splicing and checkpoints."""

import io
import math

import numpy as np
import pytest

import uavbs  # noqa: F401  (registers the env)
from uavbs.sim.env import UAVBSVectorEnv
from uavbs.sim.radio import (
    RadioParams,
)


def test_stream_draws_have_their_distributions():
    # Box–Muller normals, the user step (heading uniform, length U[0, u_max·Δt]) and the
    # LoS threshold, straight from the per-env streams of a 64-env batch.
    from uavbs.sim.streams import EnvStreams

    p = RadioParams.from_name("urban")
    s = EnvStreams(64, 10, p, user_step=1.5)

    def copied(
        d: object,
    ) -> object:  # the draws are views into a block that the next refill overwrites
        return type(d)(*(copied(x) if isinstance(x, tuple) else x.copy() for x in d))

    steps = [copied(s.step_draws()) for _ in range(300)]
    z = np.concatenate([d.channel.z_shadow.ravel() for d in steps]).astype(np.float64)
    n = z.size  # 192 000
    assert abs(z.mean()) < 4 / math.sqrt(n) and z.var() == pytest.approx(1.0, rel=0.02)
    assert np.mean(z**4) == pytest.approx(3.0, rel=0.05) and abs(np.mean(z**3)) < 0.05
    dx = np.concatenate([d.user_dx.ravel() for d in steps])
    dy = np.concatenate([d.user_dy.ravel() for d in steps])
    length = np.hypot(dx, dy)
    assert length.max() <= 1.5 + 1e-6 and length.mean() == pytest.approx(0.75, rel=0.01)
    assert abs(np.mean(np.arctan2(dy, dx) > 0) - 0.5) < 0.01
    thr = np.concatenate([d.channel.los_elevation.ravel() for d in steps])
    theta = math.radians(45.0)
    want = 1 / (1 + p.phi * math.exp(-p.psi * (45.0 - p.phi)))
    assert np.mean(theta > thr) == pytest.approx(want, abs=4 * math.sqrt(want * (1 - want) / n))


def test_stream_values_depend_only_on_the_seed_and_the_steps_since_seeding():
    # An env reseeded mid-block (spliced in out of phase with the block) and the envs around
    # it see exactly what single streams seeded the same way see, across several refills; a
    # reseed of every env mid-block restarts the block.
    from uavbs.sim.streams import EnvStreams

    p = RadioParams.from_name("high-rise")

    def rows(d: object, i: int) -> np.ndarray:
        return np.concatenate([d.user_dx[i], d.user_dy[i], *(x[i] for x in d.channel)])

    def single(seed: int, steps: int, skip: int = 0) -> np.ndarray:
        s = EnvStreams(1, 4, p, user_step=1.5, block=5)
        for _ in range(skip):  # a single env stepped a while, then reseeded mid-block
            s.step_draws()
        s.seed([0], [seed])
        return np.stack([rows(s.step_draws(), 0) for _ in range(steps)])

    s = EnvStreams(3, 4, p, user_step=1.5, block=5)
    s.seed(range(3), [10, 11, 12])
    got: list[list[np.ndarray]] = [[], [], []]
    for t in range(23):
        if t == 8:
            s.seed([1], [99])
        d = s.step_draws()
        for i in range(3):
            got[i].append(rows(d, i))
    np.testing.assert_array_equal(np.stack(got[0]), single(10, 23))
    np.testing.assert_array_equal(np.stack(got[2]), single(12, 23))
    np.testing.assert_array_equal(np.stack(got[1][8:]), single(99, 15))
    np.testing.assert_array_equal(np.stack(got[1][:8]), single(11, 8))
    np.testing.assert_array_equal(single(99, 15, skip=3), single(99, 15))
    # and the splice survives a checkpoint
    s2 = EnvStreams(3, 4, p, user_step=1.5, block=5)
    s2.load_state_dict(s.state_dict())
    for _ in range(12):
        np.testing.assert_array_equal(
            np.stack(rows(s2.step_draws(), 1)), np.stack(rows(s.step_draws(), 1))
        )


def test_state_dict_resumes_exactly_and_refuses_another_stream_format():
    import torch

    env = UAVBSVectorEnv(3)
    env.reset(seed=2)
    for _ in range(40):  # mid-block: the cached uniforms and the cursor matter
        env.step(np.full((3, 3), 0.2))
    saved = env.state_dict()
    buf = io.BytesIO()
    torch.save(saved, buf)
    buf.seek(0)
    loaded = torch.load(buf, weights_only=True)  # checkpoints are read this way
    want = [env.step(np.full((3, 3), -0.3))[1] for _ in range(60)]  # crosses a block refill
    other = UAVBSVectorEnv(3)
    other.reset(seed=99)
    other.load_state_dict(loaded)
    got = [other.step(np.full((3, 3), -0.3))[1] for _ in range(60)]
    np.testing.assert_array_equal(np.stack(got), np.stack(want))
    old = dict(loaded, streams={k: v for k, v in loaded["streams"].items() if k != "format"})
    with pytest.raises(ValueError, match="env streams: saved as 'pcg64-1'"):
        UAVBSVectorEnv(3).load_state_dict(old)
