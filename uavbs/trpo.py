"""TRPO (SPEC §5, the paper's Algorithm 1 corrected) as plain PyTorch: no Ray in here.

The numerics are small pure functions, each stating its equation:
`compute_gae`, `fisher_vector_product_analytic`, `fisher_vector_product_double_backprop`,
`conjugate_gradient`, `trust_region_step`, `line_search`, `fit_value`. `TRPOLearner`
composes them into `update(batch) -> UpdateStats`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np
import torch

from uavbs.config import TRPOConfig
from uavbs.nets import GaussianPolicy, ValueNet, gaussian_entropy, gaussian_kl, gaussian_log_prob

FVP = Callable[[torch.Tensor], torch.Tensor]


class Batch(NamedTuple):
    """One iteration's samples, flat over rows; rows of one env appear in time order."""

    obs: torch.Tensor  # [N, obs_dim]
    actions: torch.Tensor  # [N, act_dim], as sampled (before any env-side clipping)
    log_probs: torch.Tensor  # [N] log π_old(a|s)
    rewards: torch.Tensor  # [N]
    terminated: torch.Tensor  # [N] bool: a true end, V(s') = 0
    truncated: torch.Tensor  # [N] bool: a time limit, V(s') bootstrapped from next_obs
    cut: torch.Tensor  # [N] bool: last row of its env in this batch, bootstrapped from next_obs
    next_obs: torch.Tensor  # [N, obs_dim] the real s_{t+1} (the final obs where truncated)
    env_ids: torch.Tensor  # [N] int, globally unique per env stream


# ----------------------------------------------------------------------------- GAE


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
    d, c, r, tl = delta.tolist(), cont.tolist(), rewards[order].tolist(), tail.tolist()
    adv, ret = [0.0] * n, [0.0] * n
    a_next = r_next = 0.0
    gl = gamma * lam
    for i in range(n - 1, -1, -1):
        if c[i]:
            a_next = d[i] + gl * a_next
            r_next = r[i] + gamma * r_next
        else:
            a_next = d[i]
            r_next = r[i] + tl[i]
        adv[i], ret[i] = a_next, r_next
    out_a, out_r = np.empty(n), np.empty(n)
    out_a[order], out_r[order] = adv, ret
    return out_a, out_r


# ----------------------------------------------------------------------------- Fisher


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


# ----------------------------------------------------------------------------- CG, step, search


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
    """Full step sqrt(2δ / xᵀFx)·x (the paper prints F⁻¹ in the denominator; xᵀFx = gᵀF⁻¹g).

    None if xᵀFx is not a positive finite number (the step would be meaningless).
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


def mlp_regression_grads(
    linears: list[torch.nn.Linear], tanh: bool, x: torch.Tensor, y: torch.Tensor, low: torch.dtype | None = None
) -> torch.Tensor:
    """L = (1/n)·Σ (f(x) − y)² for the MLP f = W_L·σ(…σ(W_1 x + b_1)…) + b_L, by hand.

    Sets each layer's `.grad` and returns L. Backprop: g_L = 2(f − y)/n; for layer l with
    input h_{l−1}: ∂L/∂W_l = g_lᵀ h_{l−1}, ∂L/∂b_l = Σ g_l, g_{l−1} = (g_l W_l) ⊙ σ'(z_{l−1})
    with σ' = 1 − h² (tanh) or [h > 0] (relu) from the cached outputs; no autograd graph.
    `low=torch.bfloat16` runs the three matmuls of every hidden-to-hidden layer (the 400×300
    one: ~80% of the FLOPs) in bfloat16 with float32 accumulation, ~4× faster here, and
    everything else in float32: mixed precision, an option (`trpo.value_matmul`).
    Written for few, fused kernels (addmm, in-place bias and activation, `tanh_backward`),
    since at minibatch 256 the fresh temporaries cost as much as the arithmetic.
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
    value: ValueNet, optimizer: torch.optim.Optimizer, obs: torch.Tensor, targets: torch.Tensor,
    epochs: int, minibatch: int, generator: torch.Generator, predictions: torch.Tensor | None = None,
    low: torch.dtype | None = None,
) -> tuple[float, float]:  # fmt: skip
    """Minimise (1/N)·Σ (V(s_t) − R̂_t)² by Adam on shuffled minibatches, in the value net's
    normalised units ((V − μ_R)/σ_R against (R̂ − μ_R)/σ_R: the same minimiser, a sane
    scale); returns the MSE before and after in the units of R̂. `predictions`: V(obs)
    before the fit, if the caller has it (saves a forward pass). The gradients are
    `mlp_regression_grads`: autograd's numbers (tested) without its overhead."""
    linears = [m for m in value.trunk if isinstance(m, torch.nn.Linear)] + [value.head]
    tanh = isinstance(value.trunk[1], torch.nn.Tanh)
    with torch.no_grad():
        before = float((((value(obs) if predictions is None else predictions) - targets) ** 2).mean())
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


# ----------------------------------------------------------------------------- the update


@dataclass
class UpdateStats:
    accepted: bool = False
    rejected_reason: str = ""
    kl: float = 0.0
    expected_improvement: float = 0.0
    actual_improvement: float = 0.0
    line_search_steps: int = 0
    step_frac: float = 0.0
    entropy: float = 0.0
    policy_std: float = 0.0
    value_loss_before: float = 0.0
    value_loss_after: float = 0.0
    explained_variance: float = 0.0
    grad_norm: float = 0.0
    advantage_mean: float = 0.0
    time_gae: float = 0.0
    time_policy: float = 0.0
    time_value: float = 0.0

    def as_dict(self) -> dict[str, float | bool | str]:
        return asdict(self)


class TRPOLearner:
    """Both nets, the value optimiser and `update(batch)`; CPU, one process, no Ray."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: TRPOConfig, seed: int = 0):
        torch.manual_seed(seed)
        self.cfg = cfg
        self.policy = GaussianPolicy(obs_dim, act_dim, cfg)
        self.value = ValueNet(obs_dim, cfg)
        self.value_opt = torch.optim.Adam(self.value.parameters(), lr=cfg.value_lr, fused=True)
        self.generator = torch.Generator().manual_seed(seed + 1)  # the policy step's (FVP subsample)
        self.value_generator = torch.Generator().manual_seed(seed + 2)  # the value fit's minibatches

    def update(self, batch: Batch) -> UpdateStats:
        cfg, stats = self.cfg, UpdateStats()
        t0 = time.perf_counter()
        floats = (batch.obs, batch.actions, batch.log_probs, batch.rewards, batch.next_obs)
        if not all(bool(torch.isfinite(x).all()) for x in floats):
            stats.rejected_reason = "non-finite values in the batch"
            return stats
        with torch.no_grad():
            values = self.value(batch.obs)
            next_values = next_state_values(self.value, batch, values)
        adv_np, ret_np = compute_gae(
            batch.rewards.double().numpy(), values.double().numpy(), next_values.double().numpy(),
            batch.terminated.numpy(), batch.truncated.numpy(), batch.cut.numpy(), batch.env_ids.numpy(),
            cfg.gamma, cfg.gae_lambda, cfg.bootstrap_truncation,
        )  # fmt: skip
        adv = torch.as_tensor(adv_np, dtype=torch.float32)
        if cfg.value_target == "lambda_returns":  # TD(λ) targets: Â + V(s)
            ret_np = adv_np + values.double().numpy()
        returns = torch.as_tensor(ret_np, dtype=torch.float32)
        stats.advantage_mean = float(adv.mean())
        if cfg.normalize_advantages and adv.numel() > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        if not (torch.isfinite(adv).all() and torch.isfinite(returns).all()):
            stats.rejected_reason = "non-finite advantages or returns"
            return stats
        stats.time_gae = time.perf_counter() - t0

        # Given Â and R̂, the policy step and the value fit touch disjoint state (policy vs value
        # net, optimiser, generator), so with two or more torch threads they can run at once,
        # one thread each: measured faster than running each on both threads in turn.
        self.value.update_stats(returns)
        low = None if cfg.value_matmul == "float32" else torch.bfloat16

        def value_fit() -> tuple[float, float, float]:
            t = time.perf_counter()
            v, opt, gen = self.value, self.value_opt, self.value_generator
            before, after = fit_value(v, opt, batch.obs, returns, cfg.value_epochs, cfg.value_minibatch, gen,
                                      predictions=values, low=low)  # fmt: skip
            return before, after, time.perf_counter() - t

        threads = torch.get_num_threads()
        t1 = time.perf_counter()
        if cfg.concurrent_value_fit and threads >= 2:
            torch.set_num_threads(1)  # process-wide: both threads' ops run single-threaded
            try:
                with ThreadPoolExecutor(1, thread_name_prefix="uavbs-value-fit") as pool:
                    fit = pool.submit(value_fit)
                    self._policy_step(batch, adv, stats)
                    stats.time_policy = time.perf_counter() - t1
                    before, after, stats.time_value = fit.result()
            finally:
                torch.set_num_threads(threads)
        else:
            self._policy_step(batch, adv, stats)
            stats.time_policy = time.perf_counter() - t1
            before, after, stats.time_value = value_fit()
        stats.value_loss_before, stats.value_loss_after = before, after
        var = float(returns.var())
        stats.explained_variance = 1.0 - float((returns - values).var()) / var if var > 0 else 0.0
        return stats

    def _policy_step(self, batch: Batch, adv: torch.Tensor, stats: UpdateStats) -> None:
        cfg, policy = self.cfg, self.policy
        params = list(policy.parameters())
        old = flat_params(policy)
        mu, ls = policy(batch.obs)  # at θ_old: the surrogate's graph and π_old in one forward
        mu_old, ls_old = mu.detach(), ls.detach()
        stats.entropy = float(gaussian_entropy(ls_old).mean())
        stats.policy_std = float(torch.exp(ls_old).mean())

        def surrogate_and_kl() -> tuple[float, float]:
            with torch.no_grad():
                mu, ls = policy(batch.obs)
                ratio = torch.exp(gaussian_log_prob(mu, ls, batch.actions) - batch.log_probs)
                return float((ratio * adv).mean()), float(gaussian_kl(mu_old, ls_old, mu, ls).mean())

        surrogate = (torch.exp(gaussian_log_prob(mu, ls, batch.actions) - batch.log_probs) * adv).mean()
        g = torch.cat([x.reshape(-1) for x in torch.autograd.grad(surrogate, params)])
        stats.grad_norm = float(g.norm())
        if not torch.isfinite(g).all():
            stats.rejected_reason = "non-finite policy gradient"
            return
        fvp_obs = batch.obs
        if cfg.fvp_fraction < 1.0:
            n = batch.obs.shape[0]
            k = min(n, max(cfg.fvp_min_states, int(cfg.fvp_fraction * n)))
            fvp_obs = batch.obs[torch.randperm(n, generator=self.generator)[:k]] if k < n else batch.obs
        if cfg.fvp == "analytic":
            low = None if cfg.fvp_matmul == "float32" else torch.bfloat16
            fvp = fisher_vector_product_analytic(policy, fvp_obs, low)
        else:
            fvp = fisher_vector_product_double_backprop(policy, fvp_obs)
        x = conjugate_gradient(fvp, g, cfg.cg_iters, cfg.cg_damping, cfg.cg_residual_tol)
        step = trust_region_step(x, fvp(x) + cfg.cg_damping * x, cfg.max_kl)
        if step is None or not torch.isfinite(step).all():
            stats.rejected_reason = "xᵀFx not positive and finite"
            return
        stats.expected_improvement = float(g @ step)
        result = line_search(policy, old, step, surrogate_and_kl, float(surrogate.detach()), cfg.max_kl,
                             cfg.backtrack_coef, cfg.backtrack_iters)  # fmt: skip
        stats.accepted, stats.line_search_steps, stats.step_frac = result.accepted, result.steps, result.step_frac
        stats.expected_improvement *= result.step_frac
        if result.accepted:
            stats.kl, stats.actual_improvement = result.kl, result.surrogate_gain
        else:
            stats.rejected_reason = "line search found no step"

    # -- weights for the samplers
    def policy_state(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().clone() for k, v in self.policy.state_dict().items()}
