"""Fisher-vector products of the diagonal-Gaussian policy, and flat parameter vectors."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch

from uavbs.learn.nets import GaussianPolicy, gaussian_kl

FVP = Callable[[torch.Tensor], torch.Tensor]


def flat_params(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in module.parameters()])


def set_flat_params(module: torch.nn.Module, flat: torch.Tensor) -> None:
    i = 0
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(flat[i : i + p.numel()].view_as(p))
            i += p.numel()


class _Trunk(NamedTuple):
    """The policy trunk's layers and what one FVP closure caches of them (no autograd)."""

    linears: list[torch.nn.Linear]
    hs: list[torch.Tensor]  # layer inputs h_0 … h_L
    deriv: list[torch.Tensor]  # σ'(z_l) from the layer outputs
    low: torch.dtype | None
    hs_low: dict[int, torch.Tensor]  # the hidden-to-hidden layers' inputs in `low`, cast once
    w_low: dict[int, torch.Tensor]  # and their weights


def _trunk(policy: GaussianPolicy, obs: torch.Tensor, low: torch.dtype | None) -> _Trunk:
    linears = [m for m in policy.trunk if isinstance(m, torch.nn.Linear)]
    act = next(m for m in policy.trunk if not isinstance(m, torch.nn.Linear))
    hs = [policy.policy_input(obs)]
    for lin in linears:
        hs.append(act(lin(hs[-1])))
    tanh = isinstance(act, torch.nn.Tanh)
    deriv = [(1.0 - h * h) if tanh else (h > 0).to(h.dtype) for h in hs[1:]]
    mixed = range(1, len(linears)) if low is not None else range(0)
    hs_low = {i: hs[i].to(low) for i in mixed}
    w_low = {i: linears[i].weight.to(low) for i in mixed}
    return _Trunk(linears, hs, deriv, low, hs_low, w_low)


def _trunk_tangent(t: _Trunk, tang: dict[int, torch.Tensor]) -> torch.Tensor:
    """J_trunk·v: the tangent of the last hidden layer's output (the observation's is zero)."""
    dh = None
    for i, (lin, h, dv) in enumerate(zip(t.linears, t.hs[:-1], t.deriv, strict=True)):
        if i in t.hs_low:
            dz = (t.hs_low[i] @ tang[id(lin.weight)].T.to(t.low)).float()
            dz += (dh.to(t.low) @ t.w_low[i].T).float()
            dz += tang[id(lin.bias)]
        else:
            dz = torch.addmm(tang[id(lin.bias)], h, tang[id(lin.weight)].T)
            if dh is not None:
                dz.addmm_(dh, lin.weight.T)
        dh = dz.mul_(dv)
    return dh


def _trunk_backward(t: _Trunk, g_h: torch.Tensor, grads: dict[int, torch.Tensor]) -> None:
    """J_truncᵀ·g: each trunk layer's gradient from the last hidden layer's `g_h` (overwritten)."""
    for i in range(len(t.linears) - 1, -1, -1):
        lin, g_z = t.linears[i], g_h.mul_(t.deriv[i])
        grads[id(lin.bias)] = g_z.sum(0)
        if i in t.hs_low:
            g_low = g_z.to(t.low)
            grads[id(lin.weight)] = (g_low.T @ t.hs_low[i]).float()
            g_h = (g_low @ t.w_low[i]).float()
        else:
            grads[id(lin.weight)] = g_z.T @ t.hs[i]
            if i:
                g_h = g_z @ lin.weight


def fisher_vector_product_analytic(
    policy: GaussianPolicy, obs: torch.Tensor, low: torch.dtype | None = None
) -> FVP:
    """v ↦ F v with F = (1/n)·Σ_s Jᵀ M J, the Fisher of a diagonal Gaussian in (μ, log σ).

    J stacks the Jacobians of μ(s) and log σ(s) w.r.t. θ; M is diagonal, 1/σ² for the mean
    and 2 for log σ (0 where the log-σ clamp is active, i.e. outside [min, max]: at a bound the
    clamp passes the gradient, as torch's does). This equals the Hessian of the mean KL at θ_old.
    Jv is propagated forward through the cached activations and Jᵀu backward, by hand: four
    large matmuls per hidden layer and no autograd graph. `low=torch.bfloat16` runs the four
    matmuls of every hidden-to-hidden layer (the 400×300 one: most of the FLOPs) in bfloat16 with
    float32 accumulation (`trpo.fvp_matmul`). F only sets the search direction; the line search
    still checks the exact KL in float32.
    """
    n = obs.shape[0]
    with torch.no_grad():
        trunk = _trunk(policy, obs, low)
        raw_ls = policy.log_std(trunk.hs[-1])
        ls = raw_ls.clamp(policy.log_std_min, policy.log_std_max)
        free = ((raw_ls >= policy.log_std_min) & (raw_ls <= policy.log_std_max)).to(obs.dtype)
        weights = (torch.exp(-2.0 * ls) / n, 2.0 * free / n)
    params = list(policy.parameters())
    sizes = [p.numel() for p in params]
    h = trunk.hs[-1]
    # the linear heads stacked into one [d·k, H] weight: one skinny matmul each way, not k
    lin_heads = [m for m in (policy.mean, policy.log_std) if hasattr(m, "weight")]
    w_heads = torch.cat([m.weight for m in lin_heads])
    m_heads = torch.cat(weights[: len(lin_heads)], 1)  # M of the stacked heads' outputs
    d = policy.mean.weight.shape[0]

    def fvp(v: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            parts = torch.split(v, sizes)
            tang = {id(p): t.view_as(p) for t, p in zip(parts, params, strict=True)}
            dh = _trunk_tangent(trunk, tang)
            dw = torch.cat([tang[id(m.weight)] for m in lin_heads])
            db = torch.cat([tang[id(m.bias)] for m in lin_heads])
            u = torch.addmm(db, h, dw.T).addmm_(dh, w_heads.T).mul_(m_heads)  # M·J·v of the heads
            grads: dict[int, torch.Tensor] = {}
            g_w = u.T @ h
            for k, m in enumerate(lin_heads):
                grads[id(m.weight)], grads[id(m.bias)] = (
                    g_w[k * d : (k + 1) * d],
                    u[:, k * d : (k + 1) * d].sum(0),
                )
            if len(lin_heads) == 1:  # a free log-std vector: its tangent is db in every state
                grads[id(policy.log_std.bias)] = (weights[1] * tang[id(policy.log_std.bias)]).sum(0)
            _trunk_backward(trunk, u @ w_heads, grads)
            return torch.cat([grads[id(p)].reshape(-1) for p in params])

    return fvp


def fisher_vector_product_double_backprop(policy: GaussianPolicy, obs: torch.Tensor) -> FVP:
    """v ↦ ∇_θ((∇_θ KL̄)·v), KL̄ = mean_s KL(π_old ‖ π_θ) at θ = θ_old (as sb3-contrib does)."""
    params = list(policy.parameters())
    mean, log_std = policy(obs)
    kl = gaussian_kl(mean.detach(), log_std.detach(), mean, log_std).mean()
    grads = torch.cat([g.reshape(-1) for g in torch.autograd.grad(kl, params, create_graph=True)])

    def fvp(v: torch.Tensor) -> torch.Tensor:
        hv = torch.autograd.grad(grads @ v, params, retain_graph=True)
        return torch.cat([g.reshape(-1) for g in hv])

    return fvp
