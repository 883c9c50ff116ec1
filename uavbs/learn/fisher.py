"""Products with the policy's Jacobian: Fisher-vector products and the surrogate's gradient."""

from __future__ import annotations

from collections.abc import Callable

import torch

from uavbs.learn.nets import GaussianPolicy, gaussian_kl, trunk_activation

FVP = Callable[[torch.Tensor], torch.Tensor]


def flat_params(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in module.parameters()])


def masked_fvp(fvp: FVP, mask: torch.Tensor) -> FVP:
    """v ↦ P·F·P·v with P = diag(mask), mask 0/1: the Fisher matrix of the parameters where mask
    is 1, the others held. Conjugate gradient on it from a gradient P·g stays in that subspace,
    so the step leaves the held parameters where they are."""
    return lambda v: fvp(v * mask) * mask


def set_flat_params(module: torch.nn.Module, flat: torch.Tensor) -> None:
    i = 0
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(flat[i : i + p.numel()].view_as(p))
            i += p.numel()


def _width(k: int) -> int:
    """Columns of an augmented layer input: k values, a column of ones, zeros to a multiple of 32."""
    return -(-(k + 1) // 32) * 32


def _augmented(h: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """[h | 1 | 0]: a layer's input with a column of ones, so that [h | 1]·[W | b]ᵀ = h Wᵀ + b."""
    n, k = h.shape
    out = torch.zeros(n, _width(k), dtype=dtype)
    out[:, :k].copy_(h)
    out[:, k] = 1.0
    return out


def _transposed(x: torch.Tensor, block: int = 512) -> torch.Tensor:
    """x.T, contiguous, copied in blocks of rows (one whole-matrix strided copy is ~5× slower)."""
    out = torch.empty(x.shape[1], x.shape[0], dtype=x.dtype)
    for s in range(0, x.shape[0], block):
        out[:, s : s + block].copy_(x[s : s + block].T)
    return out


def _augmented_weight(
    layers: list[torch.nn.Linear], tang: dict[int, torch.Tensor], dtype: torch.dtype
) -> torch.Tensor:
    """[W | b | 0] of the layers' tangents, stacked: the weight that `_augmented` inputs meet."""
    k = layers[0].in_features
    out = torch.zeros(sum(m.out_features for m in layers), _width(k), dtype=dtype)
    row = 0
    for m in layers:
        out[row : row + m.out_features, :k].copy_(tang[id(m.weight)])
        out[row : row + m.out_features, k].copy_(tang[id(m.bias)])
        row += m.out_features
    return out


class PolicyJacobian:
    """The policy's outputs on a batch of states at θ, and products with J = ∂(μ, ℓ)/∂θ.

    ℓ is the raw (unclamped) log-std head; callers fold the clamp's derivative (`free`) into
    what they multiply. Cached once: each layer's input as [h | 1] (so biases ride in the
    matmuls and their gradients come out of the weight-gradient matmul) and its transpose (so
    that matmul contracts over the states without a transposed operand), and σ'(z) of every
    trunk layer. A product is then four matmuls and two multiplies per layer into preallocated
    buffers, with no autograd graph. With `low=torch.bfloat16` the trunk (its cache, tangents,
    back-propagated gradients and matmuls) runs in bfloat16 with float32 accumulation inside
    each matmul; the heads (the output tangents, M and the heads' own matmuls) and μ, ℓ stay
    in the policy's dtype, which is where rounding moved the products most (docs/performance.md).
    """

    def __init__(self, policy: GaussianPolicy, obs: torch.Tensor, low: torch.dtype | None = None):
        if policy.state_size:
            raise NotImplementedError(
                "the analytic Jacobian products are for feed-forward policies"
            )
        dt, lo = obs.dtype, low or obs.dtype
        self.policy, self.dtype, self.low = policy, dt, lo
        self.linears = [m for m in policy.trunk if isinstance(m, torch.nn.Linear)]
        act = next(m for m in policy.trunk if not isinstance(m, torch.nn.Linear))
        tanh = trunk_activation(policy.trunk) == "tanh"
        self.heads = [m for m in (policy.mean, policy.log_std) if isinstance(m, torch.nn.Linear)]
        self.params = list(policy.parameters())
        last = len(self.linears) - 1
        n = obs.shape[0]
        with torch.no_grad():
            h = policy.policy_input(obs)
            self.inputs, self.derivs = [_augmented(h, lo)], []
            for i, lin in enumerate(self.linears):
                h = act(lin(h))
                d = (
                    torch.addcmul(torch.ones((), dtype=dt), h, h, value=-1)
                    if tanh
                    else (h > 0).to(dt)
                )
                self.derivs.append(d if i == last else d.to(lo))
                self.inputs.append(_augmented(h, dt if i == last else lo))
            self.inputs_t = [_transposed(x) for x in self.inputs]
            self.mean = policy.mean(h)
            raw = policy.log_std(h)
            self.log_std = raw.clamp(policy.log_std_min, policy.log_std_max)
            self.free = ((raw >= policy.log_std_min) & (raw <= policy.log_std_max)).to(dt)
            # copies at θ_old (a float32 `.to` would alias the live weights the line search moves)
            self.weights = [lin.weight.to(lo, copy=True) for lin in self.linears]
            self.weights_t = [w.T.contiguous() for w in self.weights]
            self.w_heads = torch.cat([m.weight for m in self.heads]).detach()
            self.w_heads_t = self.w_heads.T.contiguous()
        outs = [lin.out_features for lin in self.linears]
        self.pre = [torch.empty(n, k, dtype=lo) for k in outs]  # dz and g_z of each layer
        self.post = [torch.empty(n, k, dtype=lo) for k in outs]  # dh and g_h
        self.head_in = torch.empty(n, outs[-1], dtype=dt)  # the last layer's, in the heads' dtype

    def jvp(self, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """J·v: the tangents (dμ, dℓ), [n, d] each, of the outputs along the flat vector v."""
        with torch.no_grad():
            parts = torch.split(v, [p.numel() for p in self.params])
            tang = {id(p): t.view_as(p) for t, p in zip(parts, self.params, strict=True)}
            last, dh = len(self.linears) - 1, None
            for i, lin in enumerate(self.linears):
                t = _augmented_weight([lin], tang, self.low)
                dz = torch.mm(self.inputs[i], t.T, out=self.pre[i])
                if dh is not None:
                    dz.addmm_(dh, self.weights_t[i])
                if i < last:
                    dh = torch.mul(dz, self.derivs[i], out=self.post[i])
                else:
                    dh = self.head_in.copy_(dz).mul_(self.derivs[i])
            u = self.inputs[-1] @ _augmented_weight(self.heads, tang, self.dtype).T
            u.addmm_(dh, self.w_heads_t)
            d = self.policy.mean.out_features
            if len(self.heads) == 2:
                return u[:, :d], u[:, d:]
            ls = tang[id(self.policy.log_std.bias)].to(self.dtype)
            return u, ls.expand(u.shape[0], -1)

    def vjp(self, g_mean: torch.Tensor, g_log_std: torch.Tensor) -> torch.Tensor:
        """Jᵀ·(g_μ, g_ℓ), [n, d] each: the flat parameter gradient of Σ_s g_μ(s)·μ(s) + g_ℓ(s)·ℓ(s)."""
        with torch.no_grad():
            grads: dict[int, torch.Tensor] = {}
            if len(self.heads) == 2:
                u = torch.cat([g_mean, g_log_std], 1)
            else:
                u = g_mean
                grads[id(self.policy.log_std.bias)] = g_log_std.sum(0)
            _split(self.inputs_t[-1] @ u, self.heads, grads)
            g = torch.mm(u, self.w_heads, out=self.head_in).mul_(self.derivs[-1])
            g = self.pre[-1].copy_(g)
            for i in range(len(self.linears) - 1, -1, -1):
                _split(self.inputs_t[i] @ g, [self.linears[i]], grads)
                if i:
                    gh = torch.mm(g, self.weights[i], out=self.post[i - 1])
                    g = torch.mul(gh, self.derivs[i - 1], out=self.pre[i - 1])
            return torch.cat([grads[id(p)].reshape(-1).to(self.dtype) for p in self.params])


def _split(
    aug_t: torch.Tensor, layers: list[torch.nn.Linear], grads: dict[int, torch.Tensor]
) -> None:
    """Each layer's (∂W, ∂b) from the augmented gradient [width, Σ out] = [∂W | ∂b]ᵀ, stacked."""
    col = 0
    for m in layers:
        k = m.in_features
        grads[id(m.weight)] = aug_t[:k, col : col + m.out_features].T
        grads[id(m.bias)] = aug_t[k, col : col + m.out_features]
        col += m.out_features


def fisher_vector_product_analytic(
    policy: GaussianPolicy,
    obs: torch.Tensor,
    low: torch.dtype | None = None,
    jacobian: PolicyJacobian | None = None,
) -> FVP:
    """v ↦ F v with F = (1/n)·Σ_s Jᵀ M J, the Fisher of a diagonal Gaussian in (μ, log σ).

    J stacks the Jacobians of μ(s) and log σ(s) w.r.t. θ; M is diagonal, 1/σ² for the mean
    and 2 for log σ (0 where the log-σ clamp is active, i.e. outside [min, max]: at a bound the
    clamp passes the gradient, as torch's does). This equals the Hessian of the mean KL at θ_old.
    Jv and Jᵀ(M·Jv) are `PolicyJacobian.jvp` and `.vjp`; `low=torch.bfloat16`
    (`trpo.fvp_matmul`) runs the trunk in bfloat16. F only sets the search direction: the line
    search still checks the exact KL in float32. `jacobian`: one already built on `obs` (the
    policy step shares it with the gradient).
    """
    jac = jacobian or PolicyJacobian(policy, obs, low)
    n = obs.shape[0]
    with torch.no_grad():
        w_mean, w_log_std = torch.exp(-2.0 * jac.log_std) / n, 2.0 * jac.free / n

    def fvp(v: torch.Tensor) -> torch.Tensor:
        d_mean, d_log_std = jac.jvp(v)
        return jac.vjp(d_mean * w_mean, d_log_std * w_log_std)

    return fvp


def fisher_vector_product_double_backprop(
    policy: GaussianPolicy,
    obs: torch.Tensor | None,
    outputs: Callable[[], tuple[torch.Tensor, torch.Tensor]] | None = None,
) -> FVP:
    """v ↦ ∇_θ((∇_θ KL̄)·v), KL̄ = mean_s KL(π_old ‖ π_θ) at θ = θ_old (as sb3-contrib does).
    `outputs()`: (μ, log σ) of the states with the autograd graph, instead of `policy(obs)` (a
    recurrent policy replayed over its sequences)."""
    params = list(policy.parameters())
    mean, log_std = outputs() if outputs is not None else policy(obs)
    kl = gaussian_kl(mean.detach(), log_std.detach(), mean, log_std).mean()
    grads = torch.cat([g.reshape(-1) for g in torch.autograd.grad(kl, params, create_graph=True)])

    def fvp(v: torch.Tensor) -> torch.Tensor:
        hv = torch.autograd.grad(grads @ v, params, retain_graph=True)
        return torch.cat([g.reshape(-1) for g in hv])

    return fvp
