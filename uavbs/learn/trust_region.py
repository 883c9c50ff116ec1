"""The trust-region step: conjugate gradient, the step length and the backtracking line search."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import torch

from uavbs.learn.fisher import FVP, set_flat_params


def conjugate_gradient(
    fvp: FVP, b: torch.Tensor, iters: int = 10, damping: float = 0.1, residual_tol: float = 1e-10
) -> torch.Tensor:
    """Approximately solve (F + damping·I) x = b by conjugate gradients, from x = 0."""
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = r @ r
    for _ in range(iters):
        if rr <= residual_tol:
            break
        ap = fvp(p) + damping * p
        alpha = rr / (p @ ap)
        x += alpha * p
        r -= alpha * ap
        rr_new = r @ r
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def trust_region_step(x: torch.Tensor, fx: torch.Tensor, max_kl: float) -> torch.Tensor | None:
    """Full step sqrt(2δ / xᵀ·fx)·x (the paper prints F⁻¹ in the denominator; xᵀFx = gᵀF⁻¹g).

    `fx` is the curvature applied to x. `TRPOLearner` passes the damped (F + damping·I)·x that CG
    solved with, as sb3-contrib and OpenAI Baselines do: with damping λ the step is shorter than
    sqrt(2δ / xᵀFx)·x by the factor sqrt(xᵀFx / (xᵀFx + λ·xᵀx)), and the line search checks the
    exact KL either way. None if xᵀ·fx is not a positive finite number.
    """
    xfx = float(x @ fx)
    if not math.isfinite(xfx) or xfx <= 0.0:
        return None
    return math.sqrt(2.0 * max_kl / xfx) * x


class SearchResult(NamedTuple):
    accepted: bool
    steps: int  # backtracking steps tried
    step_frac: float  # α^j of the accepted step (0 if none)
    kl: float
    surrogate_gain: float


def line_search(
    policy: torch.nn.Module,
    old_params: torch.Tensor,
    full_step: torch.Tensor,
    evaluate: Callable[[], tuple[float, float]],
    surrogate_old: float,
    max_kl: float,
    coef: float = 0.8,
    max_steps: int = 10,
) -> SearchResult:
    """Try θ_old + α^j·step, j = 0, 1, …; accept the first with exact mean KL ≤ δ and a
    positive, finite surrogate improvement; otherwise restore θ_old exactly.

    `evaluate()` returns (surrogate, mean KL) at the policy's current parameters.
    """
    frac = 1.0
    for j in range(1, max_steps + 1):
        set_flat_params(policy, old_params + frac * full_step)
        surrogate, kl = evaluate()
        gain = surrogate - surrogate_old
        if math.isfinite(surrogate) and math.isfinite(kl) and kl <= max_kl and gain > 0:
            return SearchResult(True, j, frac, kl, gain)
        frac *= coef
    set_flat_params(policy, old_params)
    return SearchResult(False, max_steps, 0.0, kl, gain)
