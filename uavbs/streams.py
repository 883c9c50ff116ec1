"""Independent per-env random streams, drawn in blocks so that `step` needs no env loop.

Every env owns its own generators (from `SeedSequence(seed)`: one for resets, one per
block of step draws), so a vector env of B envs seeded `s, s+1, …` reproduces B single
envs seeded the same way, value for value. Drawing per env per step would need a Python
loop over envs; instead, each env's step generators fill blocks of `block` future steps
of uniforms at once and `step` reads one row of the stacked blocks. numpy's Generator fills element by
element, so the values an env sees do not depend on the block length: the blocks are a
cache, not a change of stream.

All of a step's randomness comes from 6K uniforms per env and is shaped, over the
whole stacked block at once (where numpy's per-call cost is amortised), by exact methods:
- user move: heading 2πu, distance u·u_max·Δt, as (dx, dy);
- LoS: the elevation above which the link is LoS, p_L⁻¹(u) (inversion: LoS ⟺ u < p_L(θ));
- shadowing: standard normals by Box–Muller from pairs (u₁, u₂);
- fading: Exp(1) = −ln(1 − u) by inversion, and from it the NLoS gain and the coupled LoS
  Nakagami-m gain in dB (`uavbs.fading`).
The Box–Muller radius and Exp(1) come from float64 uniforms (53 bits), so the tails are
kept: |z| reaches 8.6 σ and Exp(1) values go down to 1e-16; the rest uses float32 (24 bits).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from uavbs.fading import fading_db_from_log
from uavbs.radio import ChannelDraws, RadioParams, los_elevation_threshold

# Generators spawned per env, in this order; each block has its own, so that how far a
# block is filled never shifts another block's values.
_RESET, _STEP32, _STEP64 = range(3)
_CHUNK_VALUES = 8_192  # values per derivation call: large, but under malloc's mmap threshold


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
        # Blocks of ~8 k env-steps (~5 MB at K = 10) stay near the cache, while 16+ steps per
        # block amortise the per-env fill calls; any length gives the same values. At B = 256,
        # 32 steps measured ~5% faster than 128.
        self.block = block or int(np.clip(2**13 // max(1, num_envs), 16, 128))
        b, c, k = num_envs, self.block, num_users
        self._k_even = k + k % 2  # Box–Muller makes normals in pairs
        # raw uniforms: float32 where 24 bits are plenty (user move, LoS), float64 where the
        # tails need 53 (Box–Muller radius, Exp(1))
        self._uniform32 = np.empty((b, c, 3 * k), np.float32)
        self._uniform = np.empty((b, c, self._k_even + 2 * k))
        self._derived = np.empty((b, c, 8 * k), np.float32)  # dx, dy, los, z, fade ↑↓, delta ↑↓
        self._gens: list[list[np.random.Generator]] = [[] for _ in range(b)]
        self.reset_rngs: list[np.random.Generator] = [np.random.default_rng(0)] * b
        self._cursor = c  # next block row to hand out; c = empty
        self.seed(range(b), [None] * b)

    def seed(self, env_ids: Sequence[int], seeds: Sequence[int | None]) -> None:
        """(Re)seed some envs: fresh generators and a refill of their unread rows."""
        for i, s in zip(env_ids, seeds, strict=True):
            gens = [np.random.Generator(np.random.PCG64(ch)) for ch in np.random.SeedSequence(s).spawn(3)]
            self.reset_rngs[i] = gens[_RESET]
            self._gens[i] = gens
            if self._cursor < self.block:
                c = self._cursor
                self._fill(i, c)
                self._derive(self._uniform32[i, c:], self._uniform[i, c:], self._derived[i, c:])

    def _fill(self, i: int, start: int) -> None:
        gens = self._gens[i]
        gens[_STEP32].random(dtype=np.float32, out=self._uniform32[i, start:])
        gens[_STEP64].random(out=self._uniform[i, start:])

    def state_dict(self) -> dict:
        """Generator states, the cached uniforms and the cursor: enough to continue exactly."""
        import torch

        return {
            "gens": [[g.bit_generator.state for g in gens] for gens in self._gens],
            "uniform32": torch.from_numpy(self._uniform32.copy()),
            "uniform": torch.from_numpy(self._uniform.copy()),
            "cursor": self._cursor,
        }

    def load_state_dict(self, state: dict) -> None:
        for gens, states in zip(self._gens, state["gens"], strict=True):
            for g, st in zip(gens, states, strict=True):
                g.bit_generator.state = st
        self._uniform32[...] = state["uniform32"].numpy()
        self._uniform[...] = state["uniform"].numpy()
        self._cursor = int(state["cursor"])
        self._derive(self._uniform32, self._uniform, self._derived)

    def _derive(self, u32: np.ndarray, u64: np.ndarray, out: np.ndarray) -> None:
        """Shape uniforms [..., 3K] (float32), [..., K_even + 2K] (float64) into the derived
        inputs [..., 8K], in chunks of rows."""
        a, b, dst = (x.reshape(-1, x.shape[-1]) for x in (u32, u64, out))
        chunk = max(1, _CHUNK_VALUES // self.k)  # each numpy call sees ~chunk·K values
        for lo in range(0, a.shape[0], chunk):
            self._derive_rows(a[lo : lo + chunk], b[lo : lo + chunk], dst[lo : lo + chunk])

    def _derive_rows(self, u32: np.ndarray, u64: np.ndarray, out: np.ndarray) -> None:
        k, half = self.k, self._k_even // 2
        f4 = np.float32  # trigonometry in float32: numpy vectorises it there, not in float64
        heading = u32[:, :k] * f4(2 * math.pi)
        dist = u32[:, k : 2 * k] * f4(self.user_step)
        np.multiply(dist, np.cos(heading), out=out[:, :k])
        np.multiply(dist, np.sin(heading), out=out[:, k : 2 * k])
        out[:, 2 * k : 3 * k] = los_elevation_threshold(self.radio, u32[:, 2 * k :])
        # Box–Muller: (u1, u2) -> sqrt(−2 ln(1 − u1))·(cos 2πu2, sin 2πu2); 1 − u1 ∈ (0, 1],
        # the radius from float64 so the tails keep their 53 bits
        radius = np.sqrt(np.log1p(-u64[:, :half]) * -2.0).astype(f4)
        angle = (u64[:, half : 2 * half] * (2 * math.pi)).astype(f4)
        np.multiply(radius, np.cos(angle), out=out[:, 3 * k : 3 * k + half])
        np.multiply(radius[:, : k - half], np.sin(angle[:, : k - half]), out=out[:, 3 * k + half : 4 * k])
        # Exp(1) e = −ln(1 − u) by inversion, used as ln e; u = 0 (p = 2⁻⁵³) would give −∞.
        # ln e ∈ [−87, 3.7], inside the fading table's grid, so its clamp can be skipped.
        ln_e = np.log(-np.log1p(-u64[:, 2 * half :])).astype(f4)
        np.maximum(ln_e, f4(-87.0), out=ln_e)
        out[:, 4 * k : 6 * k], out[:, 6 * k :] = fading_db_from_log(ln_e, self.radio.nakagami_m, clamp=False)

    def step_draws(self) -> StepDraws:
        """This step's random inputs, [B, K] views."""
        if self._cursor >= self.block:
            for i in range(self.num_envs):  # once per `block` steps, not per step
                self._fill(i, 0)
            self._derive(self._uniform32, self._uniform, self._derived)
            self._cursor = 0
        d = self._derived[:, self._cursor]
        self._cursor += 1
        k = self.k
        channel = ChannelDraws(d[:, 2 * k : 3 * k], d[:, 3 * k : 4 * k], d[:, 4 * k : 5 * k], d[:, 6 * k : 7 * k],
                               d[:, 5 * k : 6 * k], d[:, 7 * k :])  # fmt: skip
        return StepDraws(d[:, :k], d[:, k : 2 * k], channel)
