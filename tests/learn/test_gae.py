"""GAE and V(s') against closed forms and brute force."""

import numpy as np
import pytest
import torch
from helpers import bandit_batch

from uavbs.config import TRPOConfig
from uavbs.learn.batch import Batch
from uavbs.learn.fisher import (
    flat_params,
)
from uavbs.learn.gae import compute_gae
from uavbs.learn.trpo import TRPOLearner


def brute_force_gae(
    rewards, values, next_values, terminated, truncated, cut, env_ids, gamma, lam, boot=True
):
    """Per env, the direct sums Â_t = Σ_l (γλ)^l δ_{t+l} and R̂_t = Σ_l γ^l r_{t+l} + γ^L·n·V."""
    n = len(rewards)
    adv, ret = np.zeros(n), np.zeros(n)
    for e in np.unique(env_ids):
        rows = np.flatnonzero(env_ids == e)
        for a, t in enumerate(rows):
            acc_a = acc_r = 0.0
            for lag, u in enumerate(rows[a:]):
                nonterm = 0.0 if terminated[u] or (truncated[u] and not boot) else 1.0
                delta = rewards[u] + gamma * nonterm * next_values[u] - values[u]
                acc_a += (gamma * lam) ** lag * delta
                acc_r += gamma**lag * rewards[u]
                if terminated[u] or truncated[u] or cut[u] or u == rows[-1]:
                    acc_r += gamma ** (lag + 1) * nonterm * next_values[u]
                    break
            adv[t], ret[t] = acc_a, acc_r
    return adv, ret


def test_gae_single_episode_closed_form():
    # Three steps, terminated at the end: with λ = 1, Â_t = Σ γ^l r − V_t.
    r = np.array([1.0, 2.0, 3.0])
    v = np.array([0.5, 0.4, 0.3])
    nv = np.array([0.4, 0.3, 99.0])  # V(s_3) is ignored: terminated
    term = np.array([False, False, True])
    f = np.zeros(3, bool)
    adv, ret = compute_gae(r, v, nv, term, f, f, np.zeros(3, int), 0.9, 1.0)
    expect = np.array([1 + 0.9 * 2 + 0.81 * 3, 2 + 0.9 * 3, 3.0])
    np.testing.assert_allclose(ret, expect)
    np.testing.assert_allclose(adv, expect - v)


def test_gae_truncation_bootstraps_and_switch_restores_paper():
    r, v, nv = np.array([1.0, 1.0]), np.array([0.0, 0.0]), np.array([0.0, 10.0])
    trunc, f = np.array([False, True]), np.zeros(2, bool)
    ids = np.zeros(2, int)
    _, ret = compute_gae(r, v, nv, f, trunc, f, ids, 0.5, 1.0)
    assert ret.tolist() == [1 + 0.5 * (1 + 0.5 * 10), 1 + 0.5 * 10]
    _, ret = compute_gae(r, v, nv, f, trunc, f, ids, 0.5, 1.0, bootstrap_truncation=False)
    assert ret.tolist() == [1.5, 1.0]
    # terminated never bootstraps, whatever next_values says
    _, ret = compute_gae(r, v, nv, np.array([False, True]), f, f, ids, 0.5, 1.0)
    assert ret.tolist() == [1.5, 1.0]


@pytest.mark.parametrize(
    ("gamma", "lam"), [(0.99, 0.94), (1.0, 1.0), (0.0, 0.5), (0.9, 0.0), (0.7, 1.0)]
)
def test_gae_interleaved_envs_and_episodes_match_brute_force(gamma, lam):
    rng = np.random.default_rng(0)
    envs, steps = 3, 40
    ids = np.tile(np.arange(envs), steps)  # time-major interleaving
    n = len(ids)
    r, v, nv = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
    term = rng.random(n) < 0.05
    trunc = ~term & (rng.random(n) < 0.05)
    cut = np.zeros(n, bool)
    cut[-envs:] = True
    for boot in (True, False):
        got = compute_gae(r, v, nv, term, trunc, cut, ids, gamma, lam, boot)
        want = brute_force_gae(r, v, nv, term, trunc, cut, ids, gamma, lam, boot)
        np.testing.assert_allclose(got[0], want[0], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(got[1], want[1], rtol=1e-10, atol=1e-10)
    # λ = 1 makes the advantages Monte-Carlo returns minus values, when V(s_{t+1}) of an
    # interior row is the next row's V(s) (as it is for real trajectories)
    nv = nv.copy()
    inner = ~(term | trunc | cut)
    nv[:-envs][inner[:-envs]] = v[envs:][inner[:-envs]]
    adv, ret = compute_gae(r, v, nv, term, trunc, cut, ids, gamma, 1.0)
    np.testing.assert_allclose(adv, ret - v, atol=1e-10)


def test_next_state_values_reuse_equals_a_forward_over_next_obs():
    # 3 envs interleaved in time-major rows; env 1 truncates at t = 2 (next_obs is its final
    # obs, not the next row's); the last row of each env is cut; one row's next_obs is
    # tampered with, so reuse must notice and fall back to a forward pass.
    from uavbs.learn.gae import next_state_values
    from uavbs.learn.nets import ValueNet

    torch.manual_seed(0)
    steps, envs, dim = 5, 3, 4
    traj = torch.randn(steps + 1, envs, dim)
    obs, next_obs = traj[:-1].clone(), traj[1:].clone()
    truncated = torch.zeros(steps, envs, dtype=torch.bool)
    truncated[2, 1] = True
    next_obs[2, 1] = torch.randn(dim)  # the final obs of the truncated episode
    next_obs[0, 2] += 1e-3  # a layout the reuse must not trust
    cut = torch.zeros(steps, envs, dtype=torch.bool)
    cut[-1] = True
    flat = lambda x: x.reshape(steps * envs, *x.shape[2:])  # noqa: E731
    n = steps * envs
    batch = Batch(
        flat(obs),
        torch.zeros(n, 3),
        torch.zeros(n),
        torch.zeros(n),
        torch.zeros(n, dtype=torch.bool),
        flat(truncated),
        flat(cut),
        flat(next_obs),
        torch.arange(envs).repeat(steps),
    )
    value = ValueNet(dim, TRPOConfig(hidden_sizes=(8,)))
    with torch.no_grad():
        got = next_state_values(value, batch, value(batch.obs))
        want = value(batch.next_obs)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-6)


def test_lambda_return_targets_are_advantages_plus_values():
    # One-step terminated episodes: R̂ = r whatever λ; the λ-return is Â + V = r as well, so
    # the two targets agree here (the λ-return uses the raw, not the normalised, Â), and the
    # value nets fitted on them end identical.
    torch.manual_seed(0)
    fits = []
    for target in ("returns", "lambda_returns"):
        learner = TRPOLearner(
            3, 2, TRPOConfig(hidden_sizes=(8,), value_target=target, normalize_advantages=True)
        )
        learner.update(bandit_batch(learner.policy))
        fits.append(flat_params(learner.value))
    torch.testing.assert_close(fits[0], fits[1])
