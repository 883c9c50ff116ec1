"""Advantages and returns: GAE over many envs' interleaved rows, and V(s') reused from the next row."""

from __future__ import annotations

import numpy as np
import torch

from uavbs.learn.batch import Batch


def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    cut: np.ndarray,
    env_ids: np.ndarray,
    gamma: float,
    lam: float,
    bootstrap_truncation: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Advantages Â (GAE) and rewards-to-go R̂ for many envs' interleaved rows.

    Per row t of an env, with t+1 its next row and `next_values[t]` = V(s_{t+1}):
        n_t = 0 if terminated (or truncated and not `bootstrap_truncation`), else 1
        c_t = 0 if the episode or the batch ends at t (terminated | truncated | cut), else 1
        δ_t = r_t + γ·n_t·V(s_{t+1}) − V(s_t)
        Â_t = δ_t + γλ·c_t·Â_{t+1}
        R̂_t = r_t + γ·(c_t·R̂_{t+1} + (1 − c_t)·n_t·V(s_{t+1}))
    This is the paper's eq. (TD) with d_t = terminated, except that a time limit (and the
    batch edge) is bootstrapped rather than treated as the end of the world. With λ = 1,
    Â = R̂ − V.
    """
    n = len(rewards)
    order = np.argsort(env_ids, kind="stable")  # each env's rows contiguous, in time order
    e = env_ids[order]
    last_of_env = np.ones(n, bool)
    last_of_env[:-1] = e[1:] != e[:-1]  # an env's last row is a cut even if the caller forgot
    term, trunc = terminated[order], truncated[order]
    nonterm = ~term & (~trunc | bootstrap_truncation)
    cont = ~(term | trunc | cut[order] | last_of_env)
    nv = next_values[order]
    delta = rewards[order] + gamma * nonterm * nv - values[order]
    tail = gamma * nonterm * nv  # used where the run stops: R̂_t = r_t + γ·n_t·V(s_{t+1})
    _, rows_per_env = np.unique(e, return_counts=True)
    if (rows_per_env == rows_per_env[0]).all():  # every env the same rows: [E, T], a loop over T
        shape = (len(rows_per_env), int(rows_per_env[0]))
        adv, ret = _recursion_over_time(
            *(x.reshape(shape) for x in (delta, cont, rewards[order], tail)), gamma, lam
        )
    else:
        adv, ret = _recursion_over_rows(delta, cont, rewards[order], tail, gamma, lam)
    out_a, out_r = np.empty(n), np.empty(n)
    out_a[order], out_r[order] = adv.ravel(), ret.ravel()
    return out_a, out_r


def _recursion_over_time(
    delta: np.ndarray, cont: np.ndarray, r: np.ndarray, tail: np.ndarray, gamma: float, lam: float
) -> tuple[np.ndarray, np.ndarray]:
    """Â and R̂ of `compute_gae` for [E, T] arrays (each env's rows in time order), backwards
    over T for all envs at once; element by element the same arithmetic as over rows."""
    adv, ret = np.empty_like(delta), np.empty_like(delta)
    a_next, r_next = np.zeros(delta.shape[0]), np.zeros(delta.shape[0])
    gl = gamma * lam
    for t in range(delta.shape[1] - 1, -1, -1):
        c = cont[:, t]
        a_next = np.where(c, delta[:, t] + gl * a_next, delta[:, t])
        r_next = np.where(c, r[:, t] + gamma * r_next, r[:, t] + tail[:, t])
        adv[:, t], ret[:, t] = a_next, r_next
    return adv, ret


def _recursion_over_rows(
    delta: np.ndarray, cont: np.ndarray, r: np.ndarray, tail: np.ndarray, gamma: float, lam: float
) -> tuple[np.ndarray, np.ndarray]:
    """The same recursion over the rows of envs of unequal lengths, one row at a time."""
    n = len(delta)
    d, c, rr, tl = delta.tolist(), cont.tolist(), r.tolist(), tail.tolist()
    adv, ret = [0.0] * n, [0.0] * n
    a_next = r_next = 0.0
    gl = gamma * lam
    for i in range(n - 1, -1, -1):
        if c[i]:
            a_next = d[i] + gl * a_next
            r_next = rr[i] + gamma * r_next
        else:
            a_next = d[i]
            r_next = rr[i] + tl[i]
        adv[i], ret[i] = a_next, r_next
    return np.asarray(adv), np.asarray(ret)


def next_state_values(value: torch.nn.Module, batch: Batch, values: torch.Tensor) -> torch.Tensor:
    """V(s_{t+1}) for every row, reusing V(s) of the row that follows in the same env.

    Inside an episode s_{t+1} is the next row's observation, so only rows whose successor
    is not in the batch (cut) or is another episode's start (terminated, truncated) need a
    forward pass of their own: about one per env instead of N. Rows are matched by env id
    in time order, and reuse is checked value for value, so a batch laid out otherwise only
    costs the forward passes it saves.
    """
    n = values.shape[0]
    order = torch.argsort(batch.env_ids, stable=True)  # each env's rows, in time order
    succ = torch.full((n,), -1, dtype=torch.long)
    same_env = batch.env_ids[order[1:]] == batch.env_ids[order[:-1]]
    succ[order[:-1][same_env]] = order[1:][same_env]
    own = (succ < 0) | batch.cut | batch.truncated | batch.terminated
    rows = torch.nonzero(~own).squeeze(1)
    mismatch = (batch.next_obs[rows] != batch.obs[succ[rows]]).any(1)
    own[rows[mismatch]] = True
    out = torch.empty_like(values)
    reuse = ~own
    out[reuse] = values[succ[reuse]]
    if own.any():
        out[own] = value(batch.next_obs[own])
    return out
