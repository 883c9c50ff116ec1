"""Independent per-env random streams, drawn in blocks so that `step` needs no env loop.

Every env owns its own generators (one per distribution, from `SeedSequence(seed)`), so a
vector env of B envs seeded `s, s+1, …` reproduces B single envs seeded the same way,
value for value. Drawing per env per step would need a Python loop over envs; instead,
each generator fills a block of `block` future steps at once and `step` reads one slice
of the stacked blocks. numpy's Generator fills element by element, so the values an env
sees do not depend on the block length: the blocks are a cache, not a change of stream.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uavbs.radio import ChannelDraws

# Generators spawned per env, in this order.
_RESET, _UNIFORM, _NORMAL, _GAMMA, _EXP = range(5)


def env_seed_sequence(seed: int | None) -> np.random.SeedSequence:
    return np.random.SeedSequence(seed)


class EnvStreams:
    """Per-env random numbers for `num_envs` envs with `num_users` users each.

    Per step and env: 3K uniforms (user heading, user speed, LoS draw), K normals
    (shadowing), 2K Gamma(m) (up, down Nakagami) and 2K Exp(1) (up, down Rayleigh).
    """

    def __init__(self, num_envs: int, num_users: int, nakagami_m: float, block: int | None = None):
        self.num_envs, self.k, self.m = num_envs, num_users, nakagami_m
        # Keep the cache near 1-2 M doubles whatever the batch; any length gives the same values.
        self.block = block or int(np.clip(2**17 // max(1, num_envs), 4, 128))
        b, c, k = num_envs, self.block, num_users
        f4 = np.float32  # the link math runs in float32; so do the draws (half the memory)
        self._uniform = np.empty((b, c, 3 * k), f4)
        self._normal = np.empty((b, c, k), f4)
        self._gamma = np.empty((b, c, 2 * k), f4)
        self._exp = np.empty((b, c, 2 * k), f4)
        self._gens: list[list[np.random.Generator]] = [[] for _ in range(b)]
        self.reset_rngs: list[np.random.Generator] = [np.random.default_rng(0)] * b
        self._cursor = c  # next block row to hand out; c = empty
        self.seed(range(b), [None] * b)

    def seed(self, env_ids: Sequence[int], seeds: Sequence[int | None]) -> None:
        """(Re)seed some envs: fresh generators and a refill of their unread rows."""
        for i, s in zip(env_ids, seeds, strict=True):
            children = env_seed_sequence(s).spawn(5)
            gens = [np.random.Generator(np.random.PCG64(ch)) for ch in children]
            self.reset_rngs[i] = gens[_RESET]
            self._gens[i] = gens
            if self._cursor < self.block:
                self._fill(i, self._cursor)

    def state_dict(self) -> dict:
        """Generator states, the cached blocks and the cursor: enough to continue exactly."""
        import torch

        return {
            "gens": [[g.bit_generator.state for g in gens] for gens in self._gens],
            "blocks": [torch.from_numpy(x.copy()) for x in (self._uniform, self._normal, self._gamma, self._exp)],
            "cursor": self._cursor,
        }

    def load_state_dict(self, state: dict) -> None:
        for gens, states in zip(self._gens, state["gens"], strict=True):
            for g, st in zip(gens, states, strict=True):
                g.bit_generator.state = st
        for dst, src in zip((self._uniform, self._normal, self._gamma, self._exp), state["blocks"], strict=True):
            dst[...] = src.numpy()
        self._cursor = int(state["cursor"])

    def _fill(self, i: int, start: int) -> None:
        g = self._gens[i]
        f4 = np.float32
        g[_UNIFORM].random(dtype=f4, out=self._uniform[i, start:])
        g[_NORMAL].standard_normal(dtype=f4, out=self._normal[i, start:])
        g[_GAMMA].standard_gamma(self.m, dtype=f4, out=self._gamma[i, start:])
        g[_EXP].standard_exponential(dtype=f4, out=self._exp[i, start:])
        # float32 Exp(1) returns exactly 0 with probability ~6e-8; a zero fade would be −inf dB
        np.maximum(self._exp[i, start:], np.finfo(f4).tiny, out=self._exp[i, start:])

    def next_step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """This step's (uniform[B,3K], normal[B,K], gamma[B,2K], exp[B,2K]) views."""
        if self._cursor >= self.block:
            for i in range(self.num_envs):  # once per `block` steps, not per step
                self._fill(i, 0)
            self._cursor = 0
        c = self._cursor
        self._cursor += 1
        return self._uniform[:, c], self._normal[:, c], self._gamma[:, c], self._exp[:, c]

    def step_draws(self) -> tuple[np.ndarray, np.ndarray, ChannelDraws]:
        """(user heading U[0,1), user speed U[0,1), channel draws) for this step, each [B, K]."""
        u, z, gm, ex = self.next_step()
        k = self.k
        draws = ChannelDraws(u[:, 2 * k :], z, gm[:, :k], ex[:, :k], gm[:, k:], ex[:, k:])
        return u[:, :k], u[:, k : 2 * k], draws
