"""A batch's rows as sequences for a recurrent policy: each env's rows in time order, cut into
chunks that start from the state the sampler stored (truncated backpropagation through time)."""

from __future__ import annotations

from typing import NamedTuple

import torch

from uavbs.learn.batch import Batch
from uavbs.learn.nets import GRUGaussianPolicy


class Sequences(NamedTuple):
    """C chunks of at most L slots, padded: slot (t, c) is row `index[t, c]` of the batch (−1 pad)."""

    obs: torch.Tensor  # [L, C, obs_dim] (zeros in the padding)
    state: torch.Tensor  # [C, H] the policy's state entering each chunk, as the sampler had it
    keep: torch.Tensor  # [L, C] 0 at an episode's first slot (the state restarts), else 1
    index: torch.Tensor  # [L, C] long: the batch row of each slot, −1 in the padding
    rows: torch.Tensor  # [M] long: each batch row's slot (flat over [L·C]), in the batch's order

    def take(self, chunks: torch.Tensor) -> Sequences:
        """The chunks `chunks` only; `rows` then lists their slots in slot order, not the batch's."""
        index = self.index[:, chunks]
        return Sequences(
            self.obs[:, chunks],
            self.state[chunks],
            self.keep[:, chunks],
            index,
            torch.nonzero(index.reshape(-1) >= 0).squeeze(1),
        )


def make_sequences(batch: Batch, length: int) -> Sequences:
    """Cut each env's rows (in time order) into chunks of `length` slots (0: one chunk per env).
    A slot's state restarts where the env's previous row ended an episode (terminated or truncated);
    a chunk's first slot starts from `batch.policy_state` of its row, which already is 0 there."""
    if batch.policy_state is None:
        raise ValueError("a recurrent policy's batch needs the sampler's policy states")
    n = batch.rewards.shape[0]
    order = torch.argsort(batch.env_ids, stable=True)  # each env's rows, in time order
    env = batch.env_ids[order]
    first = torch.ones(n, dtype=torch.bool)
    first[1:] = env[1:] != env[:-1]
    i = torch.arange(n)
    pos = i - torch.cummax(torch.where(first, i, 0), 0).values  # slot within the env's rows
    if length == 0:
        length = int(pos.max()) + 1
    t = pos % length
    chunk = torch.cumsum((t == 0).long(), 0) - 1
    c = int(chunk[-1]) + 1
    slot = t * c + chunk  # flat over [L, C]
    ended = (batch.terminated | batch.truncated)[order]
    restart = torch.zeros(n, dtype=torch.bool)
    restart[1:] = ended[:-1] & ~first[1:]
    obs = torch.zeros(length * c, batch.obs.shape[1], dtype=batch.obs.dtype)
    obs[slot] = batch.obs[order]
    keep = torch.ones(length * c)
    keep[slot] = (~restart).float()
    index = torch.full((length * c,), -1, dtype=torch.long)
    index[slot] = order
    state = batch.policy_state[order[t == 0]]
    rows = torch.empty(n, dtype=torch.long)
    rows[order] = slot
    return Sequences(
        obs.view(length, c, -1), state, keep.view(length, c), index.view(length, c), rows
    )


def replay_outputs(policy: GRUGaussianPolicy, seq: Sequences) -> tuple[torch.Tensor, torch.Tensor]:
    """(μ, log σ) of the policy at its current weights on the rows `seq.rows`, [M, act_dim] each."""
    h = policy.replay(seq.obs, seq.state, seq.keep)
    return policy.heads(h.reshape(-1, h.shape[-1])[seq.rows])
