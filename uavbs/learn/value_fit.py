"""The value fit: Adam on minibatches, with the MLP's regression gradients written by hand."""

from __future__ import annotations

import torch

from uavbs.learn.adam import FusedAdam
from uavbs.learn.nets import ValueNet, trunk_activation


def mlp_regression_grads(
    linears: list[torch.nn.Linear],
    tanh: bool,
    x: torch.Tensor,
    y: torch.Tensor,
    low: torch.dtype | None = None,
) -> torch.Tensor:
    """L = (1/n)·Σ (f(x) − y)² for the MLP f = W_L·σ(…σ(W_1 x + b_1)…) + b_L, by hand.

    Sets each layer's `.grad` and returns L. Backprop: g_L = 2(f − y)/n; for layer l with
    input h_{l−1}: ∂L/∂W_l = g_lᵀ h_{l−1}, ∂L/∂b_l = Σ g_l, g_{l−1} = (g_l W_l) ⊙ σ'(z_{l−1})
    with σ' = 1 − h² (tanh) or [h > 0] (relu) from the cached outputs; no autograd graph.
    `low=torch.bfloat16` runs the three matmuls of every hidden-to-hidden layer (the 400×300
    one: most of the FLOPs) in bfloat16 with float32 accumulation and everything else in
    float32 (`trpo.value_matmul`). Few, fused kernels (addmm, in-place bias and activation,
    `tanh_backward`): at minibatch 256 fresh temporaries cost as much as the arithmetic.
    """
    last = len(linears) - 1
    # each hidden-to-hidden weight cast once per call, used by its forward and backward matmul
    cast = {i: linears[i].weight.to(low) for i in range(1, last)} if low is not None else {}
    with torch.no_grad():
        hs, hs_low = [x], {}  # layer inputs; and their bfloat16 copies, made once
        for i, lin in enumerate(linears[:-1]):
            if i in cast:
                hs_low[i] = hs[-1].to(low)
                z = (hs_low[i] @ cast[i].T).float().add_(lin.bias)
            else:
                z = torch.addmm(lin.bias, hs[-1], lin.weight.T)
            hs.append(z.tanh_() if tanh else z.relu_())
        head = linears[-1]
        err = torch.addmm(head.bias, hs[-1], head.weight.T).squeeze(-1).sub_(y)
        loss = err.dot(err) / err.shape[0]
        g = err.mul_(2.0 / err.shape[0]).unsqueeze(1)
        for i in range(last, -1, -1):
            lin = linears[i]
            lin.bias.grad = g.sum(0)
            if i in cast:
                g_low = g.to(low)
                lin.weight.grad = (g_low.T @ hs_low[i]).float()
                back = (g_low @ cast[i]).float()
            else:
                lin.weight.grad = g.T @ hs[i]
                back = g @ lin.weight if i else None
            if back is not None:  # g_{l−1} = (g_l W_l) ⊙ σ'(z_{l−1})
                g = torch.ops.aten.tanh_backward(back, hs[i]) if tanh else back.mul_(hs[i] > 0)
    return loss


def fit_value(
    value: ValueNet,
    optimizer: FusedAdam,
    obs: torch.Tensor,
    targets: torch.Tensor,
    epochs: int,
    minibatch: int,
    generator: torch.Generator,
    predictions: torch.Tensor | None = None,
    low: torch.dtype | None = None,
) -> tuple[float, float]:
    """Minimise (1/N)·Σ (V(s_t) − R̂_t)² by Adam on shuffled minibatches, in the value net's
    normalised units ((V − μ_R)/σ_R against (R̂ − μ_R)/σ_R: the same minimiser, a sane
    scale); returns the MSE before and after in the units of R̂. `predictions`: V(obs)
    before the fit, if the caller has it (saves a forward pass). The gradients are
    `mlp_regression_grads`: autograd's numbers (tested) without its overhead."""
    linears = [m for m in value.trunk if isinstance(m, torch.nn.Linear)] + [value.head]
    tanh = trunk_activation(value.trunk) == "tanh"
    with torch.no_grad():
        before = float(
            (((value(obs) if predictions is None else predictions) - targets) ** 2).mean()
        )
        scaled = (targets - value.ret_mean) / value.ret_std
    n = obs.shape[0]
    for _ in range(epochs):
        perm = torch.randperm(n, generator=generator)
        for start in range(0, n, minibatch):
            idx = perm[start : start + minibatch]
            mlp_regression_grads(linears, tanh, obs[idx], scaled[idx], low)
            optimizer.step()
    with torch.no_grad():
        after = float(((value(obs) - targets) ** 2).mean())
    return before, after
