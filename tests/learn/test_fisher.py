"""Fisher-vector products against the KL Hessian; their low-precision path."""

import math

import pytest
import torch

from uavbs.config import TRPOConfig
from uavbs.learn.fisher import (
    PolicyJacobian,
    fisher_vector_product_analytic,
    fisher_vector_product_double_backprop,
    flat_params,
    masked_fvp,
    set_flat_params,
)
from uavbs.learn.nets import (
    GaussianPolicy,
    ValueNet,
    gaussian_kl,
    gaussian_log_prob,
    surrogate_output_gradient,
)
from uavbs.learn.trust_region import conjugate_gradient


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


@pytest.mark.slow
def test_bfloat16_fvp_is_close_to_float32_and_cg_still_solves():
    torch.manual_seed(3)
    policy = GaussianPolicy(
        10, 3, TRPOConfig()
    )  # the paper's 400-300 trunk: its middle layer runs low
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
    torch.testing.assert_close(
        fisher_vector_product_analytic(policy, obs, None)(v), fv, rtol=0, atol=0
    )


def test_set_flat_params_round_trip():
    policy, _ = _tiny_policy()
    theta = flat_params(policy) + 1.0
    set_flat_params(policy, theta)
    torch.testing.assert_close(flat_params(policy), theta)


@pytest.mark.parametrize("bound", ["min", "max"])
def test_analytic_fvp_equals_the_kl_hessian_at_an_exact_clamp_bound(bound):
    # a free log-std that sits exactly on a clamp bound: torch's clamp passes the gradient there,
    # so the KL Hessian has the full 2 on log σ, and the analytic product must agree
    torch.manual_seed(0)
    lo, hi = (0.0, 2.0) if bound == "min" else (-20.0, 0.0)
    cfg = TRPOConfig(hidden_sizes=(5, 4), log_std="parameter", log_std_min=lo, log_std_max=hi)
    policy = GaussianPolicy(3, 2, cfg).double()  # the free log-std starts at exactly 0
    assert torch.all(policy.log_std.bias == 0.0)
    obs = torch.randn(7, 3, dtype=torch.float64)
    hess = _kl_hessian(policy, obs)
    v = torch.randn(hess.shape[0], dtype=torch.float64)
    got = fisher_vector_product_analytic(policy, obs)(v)
    assert torch.linalg.norm(got - hess @ v) / torch.linalg.norm(hess @ v) <= 1e-6


def _surrogate_setup(policy, obs, seed=1):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        mu, ls = policy(obs)
    actions = mu + torch.exp(ls) * torch.randn(mu.shape, generator=g, dtype=mu.dtype)
    old = gaussian_log_prob(mu, ls, actions) + 0.1 * torch.randn(
        obs.shape[0], generator=g, dtype=mu.dtype
    )
    adv = torch.randn(obs.shape[0], generator=g, dtype=mu.dtype)
    return actions, old, adv


def _autograd_surrogate_gradient(policy, obs, actions, old, adv):
    mu, ls = policy(obs)
    surrogate = (torch.exp(gaussian_log_prob(mu, ls, actions) - old) * adv).mean()
    grads = torch.autograd.grad(surrogate, list(policy.parameters()))
    return surrogate.detach(), torch.cat([x.reshape(-1) for x in grads])


@pytest.mark.parametrize("log_std", ["state", "parameter"])
def test_jacobian_gradient_equals_autograd_of_the_surrogate(log_std):
    policy, obs = _tiny_policy(log_std)
    actions, old, adv = _surrogate_setup(policy, obs)
    want_value, want = _autograd_surrogate_gradient(policy, obs, actions, old, adv)
    jac = PolicyJacobian(policy, obs)
    value, g_mu, g_ls = surrogate_output_gradient(jac.mean, jac.log_std, actions, old, adv)
    assert float(value) == pytest.approx(float(want_value), rel=1e-12)
    torch.testing.assert_close(jac.vjp(g_mu, g_ls * jac.free), want, rtol=1e-10, atol=1e-12)


def test_jacobian_vector_product_equals_forward_mode_autodiff():
    policy, obs = _tiny_policy()
    names = [k for k, _ in policy.named_parameters()]
    v = {k: torch.randn_like(p) for k, p in policy.named_parameters()}
    params = dict(policy.named_parameters())

    def outputs(ps):
        mean = torch.func.functional_call(policy, ps, (obs,))[0]
        h = torch.func.functional_call(
            policy.trunk, {k[6:]: p for k, p in ps.items() if k.startswith("trunk.")}, (obs,)
        )
        raw = h @ ps["log_std.weight"].T + ps["log_std.bias"]
        return mean, raw

    _, (want_mean, want_raw) = torch.func.jvp(outputs, (params,), (v,))
    flat = torch.cat([v[k].reshape(-1) for k in names])
    got_mean, got_raw = PolicyJacobian(policy, obs).jvp(flat)
    torch.testing.assert_close(got_mean, want_mean, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(got_raw, want_raw, rtol=1e-10, atol=1e-12)


def test_bfloat16_gradient_is_close_to_float64():
    torch.manual_seed(3)
    policy = GaussianPolicy(10, 3, TRPOConfig())  # the paper's 400-300 trunk
    obs = torch.randn(2000, 10)
    actions, old, adv = _surrogate_setup(policy, obs)
    exact = GaussianPolicy(10, 3, TRPOConfig()).double()
    exact.load_state_dict(policy.state_dict())
    _, want = _autograd_surrogate_gradient(
        exact, obs.double(), actions.double(), old.double(), adv.double()
    )
    jac = PolicyJacobian(policy, obs, torch.bfloat16)
    _, g_mu, g_ls = surrogate_output_gradient(jac.mean, jac.log_std, actions, old, adv)
    got = jac.vjp(g_mu, g_ls * jac.free).double()
    assert float((got - want).norm() / want.norm()) < 5e-3  # measured 1e-3
    # π_old itself stays exact: the outputs are the float32 forward's, not the low trunk's
    with torch.no_grad():
        mu, ls = policy(obs)
    torch.testing.assert_close(jac.mean, mu, rtol=0, atol=0)
    torch.testing.assert_close(jac.log_std, ls, rtol=0, atol=0)


def test_jacobian_products_stay_at_theta_old_when_the_policy_moves():
    # the line search moves the live weights after the FVP is built: the cache must not follow
    policy, obs = _tiny_policy()
    jac = PolicyJacobian(policy, obs)
    v = torch.randn(flat_params(policy).shape[0], dtype=torch.float64)
    before = jac.vjp(*jac.jvp(v))
    set_flat_params(policy, flat_params(policy) + 0.5)
    torch.testing.assert_close(jac.vjp(*jac.jvp(v)), before, rtol=0, atol=0)


def test_hand_written_products_refuse_an_activation_they_do_not_implement():
    # a new entry in nets._ACTIVATIONS would otherwise get the ReLU derivative, silently
    from uavbs.learn.fisher import PolicyJacobian
    from uavbs.learn.value_fit import fit_value

    cfg = TRPOConfig(hidden_sizes=(8,))
    policy, value = GaussianPolicy(3, 2, cfg), ValueNet(3, cfg)
    obs = torch.randn(16, 3)
    PolicyJacobian(policy, obs)  # tanh: fine
    policy.trunk[1], value.trunk[1] = torch.nn.GELU(), torch.nn.GELU()
    with pytest.raises(NotImplementedError, match=r"tanh or of relu only \(found: GELU\)"):
        PolicyJacobian(policy, obs)
    opt = torch.optim.Adam(value.parameters())
    with pytest.raises(NotImplementedError, match="found: GELU"):
        fit_value(value, opt, obs, torch.randn(16), 1, 8, torch.Generator())


def test_a_masked_fvp_is_the_fisher_matrix_of_the_free_parameters_alone():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(6, 6, generator=g, dtype=torch.float64)
    fisher = a @ a.T
    mask = torch.tensor([1.0, 0.0, 1.0, 1.0, 0.0, 1.0], dtype=torch.float64)
    v = torch.randn(6, generator=g, dtype=torch.float64)
    got = masked_fvp(lambda u: fisher @ u, mask)(v)
    p = torch.diag(mask)
    torch.testing.assert_close(got, p @ fisher @ p @ v, rtol=1e-12, atol=1e-12)
    x = conjugate_gradient(masked_fvp(lambda u: fisher @ u, mask), mask * v, 10, 0.1, 1e-12)
    assert (x[mask == 0] == 0).all()  # CG stays where the mask lets it
    free = mask.bool()
    want = torch.linalg.solve(
        fisher[free][:, free] + 0.1 * torch.eye(4, dtype=torch.float64), v[free]
    )
    torch.testing.assert_close(x[free], want, rtol=1e-8, atol=1e-10)
