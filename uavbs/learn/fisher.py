"""Fisher-vector products of the diagonal-Gaussian policy, and flat parameter vectors."""

from __future__ import annotations

from collections.abc import Callable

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


def fisher_vector_product_analytic(policy: GaussianPolicy, obs: torch.Tensor, low: torch.dtype | None = None) -> FVP:
    """v ↦ F v with F = (1/n)·Σ_s Jᵀ M J, the Fisher of a diagonal Gaussian in (μ, log σ).

    J stacks the Jacobians of μ(s) and log σ(s) w.r.t. θ; M is diagonal, 1/σ² for the mean
    and 2 for log σ (0 where the log-σ clamp is active). This equals the Hessian of the
    mean KL at θ_old. Jv is propagated forward through the cached activations and Jᵀu
    backward, by hand: four large matmuls per hidden layer and no autograd graph.
    `low=torch.bfloat16` runs the four matmuls of every hidden-to-hidden layer (the 400×300
    one: ~90% of the FLOPs) in bfloat16 with float32 accumulation (`trpo.fvp_matmul`). F
    only sets the search direction; the line search still checks the exact KL in float32.
    """
    linears = [m for m in policy.trunk if isinstance(m, torch.nn.Linear)]
    act = next(m for m in policy.trunk if not isinstance(m, torch.nn.Linear))
    tanh = isinstance(act, torch.nn.Tanh)
    n = obs.shape[0]
    with torch.no_grad():
        hs = [obs]  # layer inputs h_0 … h_L
        for lin in linears:
            hs.append(act(lin(hs[-1])))
        deriv = [(1.0 - h * h) if tanh else (h > 0).to(h.dtype) for h in hs[1:]]  # σ'(z) from outputs
        raw_ls = policy.log_std(hs[-1])
        ls = raw_ls.clamp(policy.log_std_min, policy.log_std_max)
        free = ((raw_ls > policy.log_std_min) & (raw_ls < policy.log_std_max)).to(obs.dtype)
        w_mean = torch.exp(-2.0 * ls) / n
        w_ls = 2.0 * free / n
        # the layers run in `low`: hidden-to-hidden ones, with their inputs and weights cast once
        mixed = set(range(1, len(linears))) if low is not None else set()
        hs_low = {i: hs[i].to(low) for i in mixed}
        w_low = {i: linears[i].weight.to(low) for i in mixed}
    params = list(policy.parameters())
    sizes = [p.numel() for p in params]
    heads = (policy.mean, policy.log_std)

    def fvp(v: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            parts = iter(t.view_as(p) for t, p in zip(torch.split(v, sizes), params, strict=True))
            tang = {id(p): next(parts) for p in params}
            # forward: the tangent of each layer's output
            dh = None  # the observation's tangent is zero
            for i, (lin, h, dv) in enumerate(zip(linears, hs[:-1], deriv, strict=True)):
                if i in mixed:
                    dz = (hs_low[i] @ tang[id(lin.weight)].T.to(low)).float()
                    dz += (dh.to(low) @ w_low[i].T).float()
                    dz += tang[id(lin.bias)]
                else:
                    dz = torch.addmm(tang[id(lin.bias)], h, tang[id(lin.weight)].T)
                    if dh is not None:
                        dz.addmm_(dh, lin.weight.T)
                dh = dz.mul_(dv)
            h = hs[-1]
            # a free log-std vector (no weight) has tangent db for every state
            outs = [torch.addmm(tang[id(m.bias)], h, tang[id(m.weight)].T).addmm_(dh, m.weight.T)
                    if hasattr(m, "weight") else tang[id(m.bias)].expand(h.shape[0], -1) for m in heads]  # fmt: skip
            u = [w_mean * outs[0], w_ls * outs[1]]
            # backward: Jᵀ u
            grads: dict[int, torch.Tensor] = {}
            g_h = torch.zeros_like(h)
            for m, um in zip(heads, u, strict=True):
                grads[id(m.bias)] = um.sum(0)
                if hasattr(m, "weight"):
                    grads[id(m.weight)] = um.T @ h
                    g_h.addmm_(um, m.weight)
            for i in range(len(linears) - 1, -1, -1):
                lin, g_z = linears[i], g_h.mul_(deriv[i])
                grads[id(lin.bias)] = g_z.sum(0)
                if i in mixed:
                    g_low = g_z.to(low)
                    grads[id(lin.weight)] = (g_low.T @ hs_low[i]).float()
                    g_h = (g_low @ w_low[i]).float()
                else:
                    grads[id(lin.weight)] = g_z.T @ hs[i]
                    if i:
                        g_h = g_z @ lin.weight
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
