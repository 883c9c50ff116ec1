"""TRPO numerics against closed forms and brute force; the update's guarantees; a learning test."""

import math

import numpy as np
import pytest
import torch

from uavbs.config import TrialConfig, TRPOConfig
from uavbs.learn.batch import Batch
from uavbs.learn.fisher import (
    fisher_vector_product_analytic,
    fisher_vector_product_double_backprop,
    flat_params,
    set_flat_params,
)
from uavbs.learn.gae import compute_gae
from uavbs.learn.nets import GaussianPolicy, gaussian_kl, gaussian_log_prob
from uavbs.learn.trpo import TRPOLearner
from uavbs.learn.trust_region import conjugate_gradient, trust_region_step


def brute_force_gae(rewards, values, next_values, terminated, truncated, cut, env_ids, gamma, lam, boot=True):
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


@pytest.mark.parametrize(("gamma", "lam"), [(0.99, 0.94), (1.0, 1.0), (0.0, 0.5), (0.9, 0.0), (0.7, 1.0)])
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


def _tiny_policy(log_std="state"):
    torch.manual_seed(0)
    cfg = TRPOConfig(hidden_sizes=(5, 4), log_std=log_std)
    policy = GaussianPolicy(3, 2, cfg).double()
    for p in policy.parameters():  # spread the heads so that σ(s) genuinely varies with s
        torch.nn.init.normal_(p, std=0.5)
    return policy, torch.randn(7, 3, dtype=torch.float64)


def _kl_hessian(policy, obs):
    names = [k for k, _ in policy.named_parameters()]
    shapes = [p.shape for p in policy.parameters()]
    theta0 = flat_params(policy)
    with torch.no_grad():
        mu0, ls0 = policy(obs)

    def mean_kl(theta):
        ps, i = {}, 0
        for k, s in zip(names, shapes, strict=True):
            ps[k] = theta[i : i + math.prod(s)].view(s)
            i += math.prod(s)
        mu, ls = torch.func.functional_call(policy, ps, (obs,))
        return gaussian_kl(mu0, ls0, mu, ls).mean()

    return torch.autograd.functional.hessian(mean_kl, theta0)


@pytest.mark.parametrize("log_std", ["state", "parameter"])
def test_both_fisher_vector_products_equal_the_kl_hessian(log_std):
    policy, obs = _tiny_policy(log_std)
    hess = _kl_hessian(policy, obs)
    v = torch.randn(hess.shape[0], dtype=torch.float64)
    want = hess @ v
    for make in (fisher_vector_product_analytic, fisher_vector_product_double_backprop):
        got = make(policy, obs)(v)
        assert torch.linalg.norm(got - want) / torch.linalg.norm(want) <= 1e-6, make.__name__


def test_conjugate_gradient_solves_spd_system():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(30, 30, generator=g, dtype=torch.float64)
    spd = a @ a.T + 0.5 * torch.eye(30, dtype=torch.float64)
    b = torch.randn(30, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: spd @ v, b, iters=200, damping=0.0, residual_tol=1e-20)
    torch.testing.assert_close(spd @ x, b, rtol=1e-8, atol=1e-8)
    # damping solves (A + dI) x = b
    x = conjugate_gradient(lambda v: spd @ v, b, iters=200, damping=0.3, residual_tol=1e-20)
    torch.testing.assert_close(spd @ x + 0.3 * x, b, rtol=1e-8, atol=1e-8)


def test_trust_region_step_has_quadratic_kl_delta_and_rejects_bad_curvature():
    x = torch.tensor([1.0, 2.0])
    f = torch.tensor([[2.0, 0.0], [0.0, 1.0]])
    step = trust_region_step(x, f @ x, 0.02)
    assert float(0.5 * step @ f @ step) == pytest.approx(0.02)
    assert trust_region_step(x, -(f @ x), 0.02) is None
    assert trust_region_step(x, torch.tensor([float("nan"), 0.0]), 0.02) is None


def _bandit_batch(policy, n=2000, seed=0):
    """One-step episodes with reward −|a − 0.5|²: the optimum mean is 0.5 in every dim."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 3, generator=g)
    with torch.no_grad():
        mu, ls = policy(obs)
        act = mu + torch.exp(ls) * torch.randn(mu.shape, generator=g)
        logp = gaussian_log_prob(mu, ls, act)
    reward = -((act - 0.5) ** 2).sum(-1)
    ones = torch.ones(n, dtype=torch.bool)
    return Batch(obs, act, logp, reward, ones, ~ones, ~ones, obs, torch.arange(n))


def test_concurrent_value_fit_gives_the_same_numbers_as_sequential():
    """With 2 torch threads the value fit runs in a second thread; every number must be as
    with 1 thread in turn (disjoint state, own generators), and the thread count restored."""
    threads = torch.get_num_threads()
    out = {}
    try:
        for mode, n in (("sequential", 1), ("concurrent", 2)):
            torch.set_num_threads(n)
            cfg = TRPOConfig(hidden_sizes=(32, 32), fvp_fraction=0.5, fvp_min_states=10, concurrent_value_fit=True)
            learner = TRPOLearner(3, 2, cfg, seed=4)
            stats = [learner.update(_bandit_batch(learner.policy, seed=s)).as_dict() for s in range(3)]
            assert torch.get_num_threads() == n
            out[mode] = (stats, flat_params(learner.policy), flat_params(learner.value))
    finally:
        torch.set_num_threads(threads)
    (s_seq, p_seq, v_seq), (s_con, p_con, v_con) = out["sequential"], out["concurrent"]
    assert all(a["accepted"] for a in s_seq)
    for a, b in zip(s_seq, s_con, strict=True):
        assert {k: v for k, v in a.items() if not k.startswith("time")} == {
            k: v for k, v in b.items() if not k.startswith("time")}  # fmt: skip
    assert torch.equal(p_seq, p_con) and torch.equal(v_seq, v_con)


def test_accepted_step_respects_kl_and_nan_batch_changes_nothing():
    learner = TRPOLearner(3, 2, TRPOConfig(hidden_sizes=(32, 32), max_kl=0.01))
    batch = _bandit_batch(learner.policy)
    before = flat_params(learner.policy)
    with torch.no_grad():
        mu0, ls0 = learner.policy(batch.obs)
    stats = learner.update(batch)
    assert stats.accepted
    with torch.no_grad():
        mu1, ls1 = learner.policy(batch.obs)
    kl = float(gaussian_kl(mu0, ls0, mu1, ls1).mean())
    assert kl <= 0.01 + 1e-7 and kl == pytest.approx(stats.kl, rel=1e-4)
    assert stats.actual_improvement > 0
    assert not torch.equal(before, flat_params(learner.policy))

    p_before = flat_params(learner.policy).clone()
    v_before = flat_params(learner.value).clone()
    bad = _bandit_batch(learner.policy, seed=1)
    bad.rewards[5] = float("nan")
    stats = learner.update(bad)
    assert not stats.accepted and "non-finite" in stats.rejected_reason
    assert torch.equal(p_before, flat_params(learner.policy))
    assert torch.equal(v_before, flat_params(learner.value))


def test_failed_line_search_restores_parameters_exactly():
    learner = TRPOLearner(3, 2, TRPOConfig(hidden_sizes=(16,), max_kl=1e-12, backtrack_iters=2))
    before = flat_params(learner.policy).clone()
    stats = learner.update(_bandit_batch(learner.policy))
    assert not stats.accepted and stats.line_search_steps == 2
    assert torch.equal(before, flat_params(learner.policy))


def test_set_flat_params_round_trip():
    policy, _ = _tiny_policy()
    theta = flat_params(policy) + 1.0
    set_flat_params(policy, theta)
    torch.testing.assert_close(flat_params(policy), theta)


def test_trpo_learns_the_bandit():
    learner = TRPOLearner(3, 2, TRPOConfig(hidden_sizes=(32, 32), max_kl=0.05))
    first = float(_bandit_batch(learner.policy, seed=100).rewards.mean())
    for i in range(15):
        learner.update(_bandit_batch(learner.policy, seed=i))
    last = float(_bandit_batch(learner.policy, seed=101).rewards.mean())
    # The start (μ ≈ 0, σ ≈ 1) scores ≈ −2.5; a clear margin, not noise (per-batch std ≈ 0.05).
    assert last > first + 0.8, (first, last)


def test_learning_smoke_pendulum_via_trainer():
    from uavbs.system.local_trial import LocalTrainer

    cfg = TrialConfig.model_validate({
        "seed": 0, "rollout": {"env_id": "Pendulum-v1", "num_workers": 1, "num_envs_per_worker": 10},
        "trpo": {"batch_size": 2000, "hidden_sizes": [64, 64], "max_kl": 0.05},
    })  # fmt: skip
    trainer = LocalTrainer(cfg)
    rewards = [trainer.iterate()["reward"] for _ in range(25)]
    assert np.mean(rewards[-4:]) > np.mean(rewards[:4]) + 0.8, rewards


def test_value_normalization_rescale_keeps_v_exactly():
    from uavbs.learn.nets import ValueNet

    torch.manual_seed(0)
    value = ValueNet(3, TRPOConfig(hidden_sizes=(8,))).double()
    obs = torch.randn(50, 3, dtype=torch.float64)
    value.update_stats(torch.randn(200, dtype=torch.float64) * 300 + 500)  # first batch: set
    before = value(obs)
    value.update_stats(torch.randn(200, dtype=torch.float64) * 50 - 20)  # moves μ_R and σ_R
    torch.testing.assert_close(value(obs), before, rtol=1e-12, atol=1e-9)
    assert value.ret_mean != 0 and value.ret_std != 1


def test_lambda_return_targets_are_advantages_plus_values():
    # One-step terminated episodes: R̂ = r whatever λ; the λ-return is Â + V = r as well, so
    # the two targets agree here (the λ-return uses the raw, not the normalised, Â), and the
    # value nets fitted on them end identical.
    torch.manual_seed(0)
    fits = []
    for target in ("returns", "lambda_returns"):
        learner = TRPOLearner(3, 2, TRPOConfig(hidden_sizes=(8,), value_target=target, normalize_advantages=True))
        learner.update(_bandit_batch(learner.policy))
        fits.append(flat_params(learner.value))
    torch.testing.assert_close(fits[0], fits[1])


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
    batch = Batch(flat(obs), torch.zeros(n, 3), torch.zeros(n), torch.zeros(n), torch.zeros(n, dtype=torch.bool),
                  flat(truncated), flat(cut), flat(next_obs), torch.arange(envs).repeat(steps))  # fmt: skip
    value = ValueNet(dim, TRPOConfig(hidden_sizes=(8,)))
    with torch.no_grad():
        got = next_state_values(value, batch, value(batch.obs))
        want = value(batch.next_obs)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-6)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_hand_written_value_gradients_equal_autograd(activation):
    from uavbs.learn.nets import ValueNet
    from uavbs.learn.value_fit import mlp_regression_grads

    torch.manual_seed(1)
    value = ValueNet(5, TRPOConfig(hidden_sizes=(16, 12), activation=activation)).double()
    x, y = torch.randn(40, 5, dtype=torch.float64), torch.randn(40, dtype=torch.float64)
    loss = ((value.normalized(x) - y) ** 2).mean()
    want = torch.autograd.grad(loss, list(value.parameters()))
    linears = [m for m in value.trunk if isinstance(m, torch.nn.Linear)] + [value.head]
    got_loss = mlp_regression_grads(linears, activation == "tanh", x, y)
    assert float(got_loss) == pytest.approx(float(loss.detach()), rel=1e-12)
    for p, w in zip(value.parameters(), want, strict=True):
        torch.testing.assert_close(p.grad, w, rtol=1e-10, atol=1e-12)


def test_bfloat16_value_gradients_are_close_to_float32():
    from uavbs.learn.nets import ValueNet
    from uavbs.learn.value_fit import mlp_regression_grads

    torch.manual_seed(2)
    value = ValueNet(10, TRPOConfig())  # the paper's 400-300 net: its middle layer runs low
    x, y = torch.randn(256, 10), torch.randn(256)
    linears = [m for m in value.trunk if isinstance(m, torch.nn.Linear)] + [value.head]
    mlp_regression_grads(linears, True, x, y)
    exact = [p.grad.clone() for p in value.parameters()]
    mlp_regression_grads(linears, True, x, y, torch.bfloat16)
    for p, e in zip(value.parameters(), exact, strict=True):
        assert float((p.grad - e).norm() / e.norm()) < 2e-2


def test_bfloat16_fvp_is_close_to_float32_and_cg_still_solves():
    torch.manual_seed(3)
    policy = GaussianPolicy(10, 3, TRPOConfig())  # the paper's 400-300 trunk: its middle layer runs low
    obs = torch.randn(1000, 10)
    exact = fisher_vector_product_analytic(policy, obs)
    low = fisher_vector_product_analytic(policy, obs, torch.bfloat16)
    v = torch.randn(sum(p.numel() for p in policy.parameters()))
    fv = exact(v)
    assert float((low(v) - fv).norm() / fv.norm()) < 5e-3  # measured 8e-4
    # the search direction of 10 CG iterations moves by about as little
    x_exact = conjugate_gradient(exact, fv, iters=10, damping=0.1)
    x_low = conjugate_gradient(low, fv, iters=10, damping=0.1)
    assert float((x_low - x_exact).norm() / x_exact.norm()) < 5e-2
    # and a float32 FVP must not go through the low path: bit-equal to the default
    torch.testing.assert_close(fisher_vector_product_analytic(policy, obs, None)(v), fv, rtol=0, atol=0)


@pytest.mark.parametrize(("fraction", "floor", "want"), [(0.1, 50, 200), (0.1, 500, 500), (0.1, 5000, 2000),
                                                         (1.0, 5000, 2000)])  # fmt: skip
def test_fvp_subsample_has_its_fraction_and_floor(monkeypatch, fraction, floor, want):
    import uavbs.learn.trpo as trpo_module

    seen = []
    real = trpo_module.fisher_vector_product_analytic

    def spy(policy, obs, low=None):
        seen.append(obs.shape[0])
        return real(policy, obs, low)

    monkeypatch.setattr(trpo_module, "fisher_vector_product_analytic", spy)
    learner = TRPOLearner(3, 2, TRPOConfig(hidden_sizes=(16,), fvp_fraction=fraction, fvp_min_states=floor))
    learner.update(_bandit_batch(learner.policy, n=2000))
    assert seen == [want]


def test_orthogonal_init_has_the_baselines_gains():
    # init: orthogonal -> trunk W·Wᵀ = 2·I (gain √2), policy mean head gain 0.01, value head 1,
    # zero biases; the default keeps PyTorch's init (not orthogonal).
    from uavbs.learn.nets import ValueNet

    cfg = TRPOConfig(hidden_sizes=(16, 8), init="orthogonal", log_std="parameter")
    torch.manual_seed(0)
    policy, value = GaussianPolicy(20, 3, cfg), ValueNet(20, cfg)

    def gram(w: torch.Tensor) -> torch.Tensor:  # rows are orthonormal·gain when rows ≤ cols
        return w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w

    for net in (policy.trunk, value.trunk):
        for layer in (m for m in net if isinstance(m, torch.nn.Linear)):
            n = min(layer.weight.shape)
            torch.testing.assert_close(gram(layer.weight), 2.0 * torch.eye(n), atol=1e-5, rtol=0)
            assert torch.count_nonzero(layer.bias) == 0
    torch.testing.assert_close(gram(policy.mean.weight), 1e-4 * torch.eye(3), atol=1e-9, rtol=0)
    torch.testing.assert_close(gram(value.head.weight), torch.eye(1), atol=1e-6, rtol=0)
    default = GaussianPolicy(20, 3, TRPOConfig(hidden_sizes=(16, 8)))
    w = default.trunk[0].weight
    assert not torch.allclose(w @ w.T, (w @ w.T).diag().mean() * torch.eye(16), atol=1e-2)
