"""Independent per-env random streams, drawn in blocks so that `step` needs no env loop.

Every env owns its own generators (from `SeedSequence(seed)`: one for resets, one for
steps), so a vector env of B envs seeded `s, s+1, …` reproduces B single envs seeded the
same way, value for value. Drawing per env per step would need a Python loop over envs;
instead, each env's step generator fills a block of `block` future steps of uniforms at
once and `step` reads one row of the stacked blocks. numpy's Generator fills element by
element, so the values an env sees do not depend on the block length: the blocks are a
cache, not a change of stream.

All of a step's randomness comes from 6K float64 uniforms per env and is shaped, over the
whole stacked block at once (where numpy's per-call cost is amortised), by exact methods:
- user move: heading 2πu, distance u·u_max·Δt, as (dx, dy);
- LoS: the elevation above which the link is LoS, p_L⁻¹(u) (inversion: LoS ⟺ u < p_L(θ));
- shadowing: standard normals by Box–Muller from pairs (u₁, u₂);
- fading: Exp(1) = −ln(1 − u) by inversion, and from it the NLoS gain and the coupled LoS
  Nakagami-m gain in dB (`uavbs.fading`).
float64 uniforms (53 bits) keep the tails: |z| reaches 8.6 σ and Exp(1) values down to 1e-16.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from uavbs.fading import fading_db
from uavbs.radio import ChannelDraws, RadioParams, los_elevation_threshold

_RESET, _STEP = range(2)  # generators spawned per env, in this order
_CHUNK_VALUES = 16_384  # values per derivation call: large, but under malloc's mmap threshold


class StepDraws(NamedTuple):
    """One step's random inputs, [B, K] each (views into the stream's block)."""

    user_dx: np.ndarray  # m, this slot's user displacement (before the rim reflection)
    user_dy: np.ndarray
    channel: ChannelDraws


class EnvStreams:
    """Per-env random numbers for `num_envs` envs with `num_users` users each.

    `user_step` is u_max·Δt, the largest user displacement per slot; `radio` gives p_L
    and the Nakagami m that shape the draws.
    """

    def __init__(self, num_envs: int, num_users: int, radio: RadioParams, user_step: float, block: int | None = None):
        self.num_envs, self.k, self.radio, self.user_step = num_envs, num_users, radio, float(user_step)
        # Keep the cache near 1-2 M values whatever the batch; any length gives the same values.
        self.block = block or int(np.clip(2**17 // max(1, num_envs), 4, 128))
        b, c, k = num_envs, self.block, num_users
        self._k_even = k + k % 2  # Box–Muller makes normals in pairs
        self._uniform = np.empty((b, c, 5 * k + self._k_even))  # raw float64 uniforms
        self._derived = np.empty((b, c, 8 * k), np.float32)  # dx, dy, los, z, fade ×2, delta ×2
        self._gens: list[list[np.random.Generator]] = [[] for _ in range(b)]
        self.reset_rngs: list[np.random.Generator] = [np.random.default_rng(0)] * b
        self._cursor = c  # next block row to hand out; c = empty
        self.seed(range(b), [None] * b)

    def seed(self, env_ids: Sequence[int], seeds: Sequence[int | None]) -> None:
        """(Re)seed some envs: fresh generators and a refill of their unread rows."""
        for i, s in zip(env_ids, seeds, strict=True):
            gens = [np.random.Generator(np.random.PCG64(ch)) for ch in np.random.SeedSequence(s).spawn(2)]
            self.reset_rngs[i] = gens[_RESET]
            self._gens[i] = gens
            if self._cursor < self.block:
                gens[_STEP].random(out=self._uniform[i, self._cursor :])
                self._derive(self._uniform[i, self._cursor :], self._derived[i, self._cursor :])

    def state_dict(self) -> dict:
        """Generator states, the cached uniforms and the cursor: enough to continue exactly."""
        import torch

        return {
            "gens": [[g.bit_generator.state for g in gens] for gens in self._gens],
            "uniform": torch.from_numpy(self._uniform.copy()),
            "cursor": self._cursor,
        }

    def load_state_dict(self, state: dict) -> None:
        for gens, states in zip(self._gens, state["gens"], strict=True):
            for g, st in zip(gens, states, strict=True):
                g.bit_generator.state = st
        self._uniform[...] = state["uniform"].numpy()
        self._cursor = int(state["cursor"])
        self._derive(self._uniform, self._derived)

    def _derive(self, uniform: np.ndarray, out: np.ndarray) -> None:
        """Shape uniforms [..., 5K + K_even] into the derived inputs [..., 8K], in chunks."""
        w = uniform.shape[-1]
        rows, dst = uniform.reshape(-1, w), out.reshape(-1, out.shape[-1])
        chunk = max(1, _CHUNK_VALUES // w)
        for lo in range(0, rows.shape[0], chunk):
            self._derive_rows(rows[lo : lo + chunk], dst[lo : lo + chunk])

    def _derive_rows(self, u: np.ndarray, out: np.ndarray) -> None:
        k, ke = self.k, self._k_even
        heading, dist, los_u = u[:, :k] * (2 * math.pi), u[:, k : 2 * k] * self.user_step, u[:, 2 * k : 3 * k]
        np.multiply(dist, np.cos(heading), out=out[:, :k])
        np.multiply(dist, np.sin(heading), out=out[:, k : 2 * k])
        out[:, 2 * k : 3 * k] = los_elevation_threshold(self.radio, los_u)
        # Box–Muller: (u1, u2) -> sqrt(−2 ln(1 − u1))·(cos 2πu2, sin 2πu2); 1 − u1 ∈ (0, 1]
        u1, u2 = u[:, 3 * k : 3 * k + ke // 2], u[:, 3 * k + ke // 2 : 3 * k + ke] * (2 * math.pi)
        radius = np.sqrt(np.log1p(-u1) * -2.0)
        z = np.concatenate([radius * np.cos(u2), radius * np.sin(u2)], axis=1)
        out[:, 3 * k : 4 * k] = z[:, :k]
        # Exp(1) = −ln(1 − u) by inversion; exactly 0 (u = 0, p = 2⁻⁵³) would be a −inf dB fade
        e = np.maximum(-np.log1p(-u[:, 3 * k + ke :]), np.finfo(np.float32).tiny).astype(np.float32)
        fade, delta = fading_db(e, self.radio.nakagami_m)
        out[:, 4 * k : 6 * k], out[:, 6 * k :] = fade, delta

    def step_draws(self) -> StepDraws:
        """This step's random inputs, [B, K] views."""
        if self._cursor >= self.block:
            for i in range(self.num_envs):  # once per `block` steps, not per step
                self._gens[i][_STEP].random(out=self._uniform[i])
            self._derive(self._uniform, self._derived)
            self._cursor = 0
        d = self._derived[:, self._cursor]
        self._cursor += 1
        k = self.k
        channel = ChannelDraws(d[:, 2 * k : 3 * k], d[:, 3 * k : 4 * k], d[:, 4 * k : 5 * k], d[:, 6 * k : 7 * k],
                               d[:, 5 * k : 6 * k], d[:, 7 * k :])  # fmt: skip
        return StepDraws(d[:, :k], d[:, k : 2 * k], channel)
