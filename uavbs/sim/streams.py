"""Independent per-env random streams, drawn in blocks so that `step` needs no env loop.

Every env owns its generators (`SeedSequence(seed)`: one for resets, one for the step draws), so
a vector env of B envs seeded s, s+1, … reproduces B single envs seeded the same way, value for
value. Each env's step generator fills a block of `BLOCK` future steps in one call (quantity-major,
so the values depend on `BLOCK`, part of `FORMAT`); `step` reads one [B, K] row of the shaped
block. An env reseeded mid-block is spliced in out of phase and sees what a fresh env would.
A step's 6K uniforms per env are shaped by exact methods: a user move (heading, length), LoS by
inversion of p_L, Box–Muller normals for the shadowing, and Exp(1) by inversion with the coupled
Nakagami gain (`uavbs.sim.fading`); docs/performance.md tells why the layouts are as they are.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from uavbs.sim.fading import DB_PER_NEPER, nakagami_table
from uavbs.sim.radio import ChannelDraws, RadioParams, los_elevation_threshold

# Generators spawned per env, in this order: one for resets, one for the step draws.
_RESET, _STEP = range(2)
BLOCK = 32  # steps per block: 32 amortises the per-env fill call; the values depend on it
FORMAT = f"sfc64-qmajor-{BLOCK}"  # the stream layout, kept in `state_dict` so another fails clearly
_CHUNK_VALUES = 8_192  # values per derivation call: large, but under malloc's mmap threshold
# The shaped quantities, in the order of the derived buffer's second axis.
DX, DY, LOS, Z, FADE_UP, FADE_DOWN, DELTA_UP, DELTA_DOWN = range(8)


def _plain(state: dict) -> dict:
    """A bit generator's state with its arrays (SFC64 keeps a uint64[4]) as lists of ints, so
    that checkpoints load with `torch.load(weights_only=True)`; the setters accept lists."""
    return {
        k: _plain(v) if isinstance(v, dict) else v.tolist() if isinstance(v, np.ndarray) else v
        for k, v in state.items()
    }


class StepDraws(NamedTuple):
    """One step's random inputs, [B, K] each (contiguous views into the stream's block)."""

    user_dx: np.ndarray  # m, this slot's user displacement (before the rim reflection)
    user_dy: np.ndarray
    channel: ChannelDraws


class EnvStreams:
    """Per-env random numbers for `num_envs` envs with `num_users` users each.

    `user_step` is u_max·Δt, the largest user displacement per slot; `radio` gives p_L
    and the Nakagami m that shape the draws. `block` (default `BLOCK`) is for tests only:
    other lengths give other (equally valid) streams.
    """

    def __init__(
        self,
        num_envs: int,
        num_users: int,
        radio: RadioParams,
        user_step: float,
        block: int = BLOCK,
    ):
        self.num_envs, self.k, self.radio, self.user_step = (
            num_envs,
            num_users,
            radio,
            float(user_step),
        )
        self.block = c = block
        b, k = num_envs, num_users
        self._pairs = (c + 1) // 2  # Box–Muller makes normals in pairs: steps t and t + ⌈c/2⌉
        # uniforms per env and block: heading, length, LoS (c·K each, used in float32), the
        # Box–Muller radii and angles (⌈c/2⌉·K each) and the two Exp(1) (c·K each), float64
        self._values = (5 * c + 2 * self._pairs) * k
        self._per = max(1, _CHUNK_VALUES // (k * c))  # envs filled and shaped together
        self._scratch = np.empty(
            (min(b, self._per), self._values)
        )  # their uniforms, while in cache
        self._derived = np.empty((c, 8, b, k), np.float32)
        self._rows = [
            self._views(self._derived[t]) for t in range(c)
        ]  # the buffer is only written in place
        self._gens: list[list[np.random.Generator]] = [[] for _ in range(b)]
        self.reset_rngs: list[np.random.Generator] = [np.random.default_rng(0)] * b
        self._cursor = c  # next block row to hand out; c = empty
        # An env seeded mid-block at row p runs p steps behind the block: its rows p.. hold its
        # fresh block's first c − p steps and `_carry` keeps the other p for the next block.
        self._carry: dict[int, np.ndarray] = {}  # env -> [phase, 8, K]
        self.seed(range(b), [None] * b)

    def seed(self, env_ids: Sequence[int], seeds: Sequence[int | None]) -> None:
        """(Re)seed some envs: fresh generators, and their streams restart at the next step."""
        ids = list(env_ids)
        for i, s in zip(ids, seeds, strict=True):
            reset_seq, step_seq = np.random.SeedSequence(s).spawn(2)
            gens = [
                np.random.Generator(np.random.PCG64(reset_seq)),
                np.random.Generator(np.random.SFC64(step_seq)),
            ]
            self.reset_rngs[i] = gens[_RESET]
            self._gens[i] = gens
        p = self._cursor
        if p >= self.block or len(set(ids)) == self.num_envs:  # everyone restarts: a new block
            self._cursor = self.block
            self._carry.clear()
            return
        for i in ids:  # splice: rows p.. get the fresh block's first steps, the rest waits
            fresh = self._fill([i])[:, :, 0]  # [c, 8, K]
            self._derived[p:, :, i] = fresh[: self.block - p]
            self._carry[i] = fresh[self.block - p :].copy()

    def _fill(self, env_ids: list[int]) -> np.ndarray:
        """Fresh blocks for a few envs (not in `_derived`): [c, 8, len(env_ids), K]."""
        out = np.empty((self.block, 8, len(env_ids), self.k), np.float32)
        n = len(env_ids)
        u = self._scratch[:n] if n <= len(self._scratch) else np.empty((n, self._values))
        for j, i in enumerate(env_ids):
            self._gens[i][_STEP].random(out=u[j])
        self._derive(u, out)
        return out

    def _refill(self) -> None:
        """A new block for every env: fill and shape a few envs at a time (so the uniforms are
        shaped while still in cache), then splice the phase-shifted envs."""
        n, per, u = self.num_envs, self._per, self._scratch
        for lo in range(0, n, per):
            hi = min(lo + per, n)
            for i in range(lo, hi):
                self._gens[i][_STEP].random(out=u[i - lo])
            self._derive(u[: hi - lo], self._derived[:, :, lo:hi])
        for i, carry in self._carry.items():
            p = len(carry)
            fresh = self._derived[:, :, i].copy()
            self._derived[:p, :, i] = carry
            self._derived[p:, :, i] = fresh[: self.block - p]
            self._carry[i] = fresh[self.block - p :]
        self._cursor = 0

    def state_dict(self) -> dict:
        """Generator states, the shaped block, the cursor and the splices: enough to continue exactly."""
        import torch

        return {
            "format": FORMAT,
            "gens": [[_plain(g.bit_generator.state) for g in gens] for gens in self._gens],
            "derived": torch.from_numpy(self._derived.copy()),
            "cursor": self._cursor,
            "carry": {str(i): torch.from_numpy(c.copy()) for i, c in self._carry.items()},
        }

    def load_state_dict(self, state: dict) -> None:
        fmt = state.get("format", "pcg64-1")
        shape = (
            tuple(state["derived"].shape)
            if "derived" in state
            else tuple(state.get("uniform", ()).shape)
        )
        if fmt != FORMAT or shape != self._derived.shape:
            raise ValueError(
                f"env streams: saved as {fmt!r} {shape}; this uavbs reads {FORMAT!r} "
                f"{self._derived.shape} (a checkpoint of another uavbs version or env shape)"
            )
        for gens, states in zip(self._gens, state["gens"], strict=True):
            for g, st in zip(gens, states, strict=True):
                g.bit_generator.state = st
        self._derived[...] = state["derived"].numpy()
        self._cursor = int(state["cursor"])
        self._carry = {int(i): c.numpy().copy() for i, c in state["carry"].items()}

    def _derive(self, uniform: np.ndarray, out: np.ndarray) -> None:
        """Shape the uniforms of n envs [n, values] into their draws, `out` [c, 8, n, K].

        Each quantity is read once in the block's step-major order ([c, n, K], rows of K: the
        one strided pass, fused with the first operation), so the rest of the arithmetic and
        every write run over rows of n·K.
        """
        n, c, k, pairs = uniform.shape[0], self.block, self.k, self._pairs
        f4 = np.float32  # trigonometry in float32: numpy vectorises it there, not in float64
        ck, pk = c * k, pairs * k

        def steps_first(a: np.ndarray, steps: int) -> np.ndarray:  # [n, steps·K] -> [steps, n, K]
            return a.reshape(n, steps, k).transpose(1, 0, 2)

        # (order="C": numpy would otherwise lay the results out like the strided inputs)
        heading = np.multiply(steps_first(uniform[:, :ck], c), 2 * math.pi, dtype=f4, order="C")
        dist = np.multiply(
            steps_first(uniform[:, ck : 2 * ck], c), self.user_step, dtype=f4, order="C"
        )
        np.multiply(dist, np.cos(heading), out=out[:, DX])
        np.multiply(dist, np.sin(heading, out=heading), out=out[:, DY])
        los_u = steps_first(uniform[:, 2 * ck : 3 * ck], c).astype(f4, order="C")
        out[:, LOS] = los_elevation_threshold(self.radio, los_u)
        # Box–Muller: (u1, u2) -> sqrt(−2 ln(1 − u1))·(cos 2πu2, sin 2πu2) for steps t and
        # t + ⌈c/2⌉; 1 − u1 ∈ (0, 1], and −2 ln(1 − u1) is taken in float64 and rounded once,
        # so the tails keep their 53 bits
        bm = uniform[:, 3 * ck : 3 * ck + 2 * pk]
        radius = np.negative(steps_first(bm[:, :pk], pairs), order="C")
        radius = np.multiply(np.log1p(radius, out=radius), -2.0, dtype=f4)
        np.sqrt(radius, out=radius)
        angle = np.multiply(steps_first(bm[:, pk:], pairs), 2 * math.pi, dtype=f4, order="C")
        np.multiply(radius, np.cos(angle), out=out[:pairs, Z])
        np.multiply(radius[: c - pairs], np.sin(angle[: c - pairs]), out=out[pairs:, Z])
        # Exp(1) e = −ln(1 − u) by inversion, used as ln e; u = 0 (p = 2⁻⁵³) would give −∞.
        # ln e ∈ [−87, 3.7], inside the fading table's grid, so its clamp can be skipped.
        # (e in float64, rounded once to float32, which keeps its relative precision; ln in float32)
        e = (
            uniform[:, 3 * ck + 2 * pk :].reshape(n, 2, c, k).transpose(2, 1, 0, 3)
        )  # [c, up/down, n, K]
        e = np.negative(e, order="C")
        ln_e = np.negative(np.log1p(e, out=e), dtype=f4)
        np.log(ln_e, out=ln_e)
        np.maximum(ln_e, f4(-87.0), out=ln_e)
        np.multiply(
            ln_e, f4(DB_PER_NEPER), out=out[:, FADE_UP : FADE_DOWN + 1]
        )  # the NLoS gain e in dB
        out[:, DELTA_UP : DELTA_DOWN + 1] = nakagami_table(self.radio.nakagami_m).los_delta_db(
            ln_e, clamp=False
        )

    @staticmethod
    def _views(d: np.ndarray) -> StepDraws:
        channel = ChannelDraws(d[LOS], d[Z], d[FADE_UP], d[DELTA_UP], d[FADE_DOWN], d[DELTA_DOWN])
        return StepDraws(d[DX], d[DY], channel)

    def step_draws(self) -> StepDraws:
        """This step's random inputs, [B, K] views (valid until the next refill, `block` steps on)."""
        if self._cursor >= self.block:  # once per `block` steps, not per step
            self._refill()
        self._cursor += 1
        return self._rows[self._cursor - 1]
