"""Independent per-env random streams, drawn in blocks so that `step` needs no env loop.

Every env owns its own generators (from `SeedSequence(seed)`: one for resets, one per
block of step draws), so a vector env of B envs seeded `s, s+1, …` reproduces B single
envs seeded the same way, value for value. Drawing per env per step would need a Python
loop over envs; instead, each env's step generators fill blocks of `block` future steps
of uniforms at once and `step` reads one row of the stacked blocks. numpy's Generator fills element by
element, so the values an env sees do not depend on the block length: the blocks are a
cache, not a change of stream.

All of a step's randomness comes from 6K uniforms per env (drawn by SFC64, numpy's fastest
generator here, in one float64 fill per env and block) and is shaped, over the whole stacked
block at once (where numpy's per-call cost is amortised), by exact methods:
- user move: heading 2πu, distance u·u_max·Δt, as (dx, dy);
- LoS: the elevation above which the link is LoS, p_L⁻¹(u) (inversion: LoS ⟺ u < p_L(θ));
- shadowing: standard normals by Box–Muller from pairs (u₁, u₂);
- fading: Exp(1) = −ln(1 − u) by inversion, and from it the NLoS gain and the coupled LoS
  Nakagami-m gain in dB (`uavbs.fading`).
The Box–Muller radius and Exp(1) use the float64 uniforms (53 bits), so the tails are kept:
|z| reaches 8.6 σ and Exp(1) values go down to 1e-16; the rest is rounded to float32 (24 bits;
a u rounded up to 1 is a user step of the full length, or a sure NLoS, as u → 1 would be).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from uavbs.fading import DB_PER_NEPER, nakagami_table
from uavbs.radio import ChannelDraws, RadioParams, los_elevation_threshold

# Generators spawned per env, in this order: one for resets, one for the step draws.
_RESET, _STEP = range(2)
FORMAT = "sfc64-f64-2"  # the stream layout, kept in `state_dict` so an older checkpoint fails clearly
_CHUNK_VALUES = 8_192  # values per derivation call: large, but under malloc's mmap threshold


def _plain(state: dict) -> dict:
    """A bit generator's state with its arrays (SFC64 keeps a uint64[4]) as lists of ints, so
    that checkpoints load with `torch.load(weights_only=True)`; the setters accept lists."""
    return {k: _plain(v) if isinstance(v, dict) else v.tolist() if isinstance(v, np.ndarray) else v
            for k, v in state.items()}  # fmt: skip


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
        # raw uniforms per step: user move and LoS (3K, used in float32), then the Box–Muller
        # pairs and the Exp(1) draws (K_even + 2K, used in float64 for their tails)
        self._uniform = np.empty((b, c, 3 * k + self._k_even + 2 * k))
        self._derived = np.empty((b, c, 8 * k), np.float32)  # dx, dy, los, z, fade ↑↓, delta ↑↓
        self._gens: list[list[np.random.Generator]] = [[] for _ in range(b)]
        self.reset_rngs: list[np.random.Generator] = [np.random.default_rng(0)] * b
        self._cursor = c  # next block row to hand out; c = empty
        self.seed(range(b), [None] * b)

    def seed(self, env_ids: Sequence[int], seeds: Sequence[int | None]) -> None:
        """(Re)seed some envs: fresh generators and a refill of their unread rows."""
        for i, s in zip(env_ids, seeds, strict=True):
            reset_seq, step_seq = np.random.SeedSequence(s).spawn(2)
            gens = [np.random.Generator(np.random.PCG64(reset_seq)), np.random.Generator(np.random.SFC64(step_seq))]
            self.reset_rngs[i] = gens[_RESET]
            self._gens[i] = gens
            if self._cursor < self.block:
                c = self._cursor
                self._gens[i][_STEP].random(out=self._uniform[i, c:])
                self._derive(self._uniform[i, c:], self._derived[i, c:])

    def state_dict(self) -> dict:
        """Generator states, the cached uniforms and the cursor: enough to continue exactly."""
        import torch

        return {
            "format": FORMAT,
            "gens": [[_plain(g.bit_generator.state) for g in gens] for gens in self._gens],
            "uniform": torch.from_numpy(self._uniform.copy()),
            "cursor": self._cursor,
        }

    def load_state_dict(self, state: dict) -> None:
        if state.get("format") != FORMAT or tuple(state["uniform"].shape) != self._uniform.shape:
            saved = (state.get("format", "pcg64-1"), tuple(state["uniform"].shape))
            raise ValueError(f"env streams: saved as {saved[0]!r} {saved[1]}; this uavbs reads {FORMAT!r} "
                             f"{self._uniform.shape} (a checkpoint of another uavbs version or env shape)")  # fmt: skip
        for gens, states in zip(self._gens, state["gens"], strict=True):
            for g, st in zip(gens, states, strict=True):
                g.bit_generator.state = st
        self._uniform[...] = state["uniform"].numpy()
        self._cursor = int(state["cursor"])
        self._derive(self._uniform, self._derived)

    def _derive(self, uniform: np.ndarray, out: np.ndarray) -> None:
        """Shape uniforms [..., 6K + K mod 2] into the derived inputs [..., 8K], in chunks of rows."""
        a, dst = uniform.reshape(-1, uniform.shape[-1]), out.reshape(-1, out.shape[-1])
        chunk = max(1, _CHUNK_VALUES // self.k)  # each numpy call sees ~chunk·K values
        for lo in range(0, a.shape[0], chunk):
            self._derive_rows(a[lo : lo + chunk], dst[lo : lo + chunk])

    def _derive_rows(self, uniform: np.ndarray, out: np.ndarray) -> None:
        k, half = self.k, self._k_even // 2
        f4 = np.float32  # trigonometry in float32: numpy vectorises it there, not in float64
        u32, u64 = uniform[:, : 3 * k].astype(f4), uniform[:, 3 * k :]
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
        np.multiply(ln_e, f4(DB_PER_NEPER), out=out[:, 4 * k : 6 * k])  # the NLoS gain e in dB
        out[:, 6 * k :] = nakagami_table(self.radio.nakagami_m).los_delta_db(ln_e, clamp=False)

    def step_draws(self) -> StepDraws:
        """This step's random inputs, [B, K] views."""
        if self._cursor >= self.block:  # once per `block` steps, not per step
            # fill and derive a few envs at a time, so the uniforms are shaped while still in cache
            per = max(1, _CHUNK_VALUES // (self.k * self.block))
            for lo in range(0, self.num_envs, per):
                for i in range(lo, min(lo + per, self.num_envs)):
                    self._gens[i][_STEP].random(out=self._uniform[i])
                self._derive(self._uniform[lo : lo + per], self._derived[lo : lo + per])
            self._cursor = 0
        d = self._derived[:, self._cursor]
        self._cursor += 1
        k = self.k
        channel = ChannelDraws(d[:, 2 * k : 3 * k], d[:, 3 * k : 4 * k], d[:, 4 * k : 5 * k], d[:, 6 * k : 7 * k],
                               d[:, 5 * k : 6 * k], d[:, 7 * k :])  # fmt: skip
        return StepDraws(d[:, :k], d[:, k : 2 * k], channel)
