"""TRPO (spec §5, the paper's Algorithm 1 corrected): `TRPOLearner` composes the pure functions
of `gae`, `fisher`, `trust_region` and `value_fit` into `update(batch) -> UpdateStats`. No Ray in here.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

import torch

from uavbs.config import TRPOConfig
from uavbs.learn.adam import FusedAdam
from uavbs.learn.auxiliary import AuxiliaryPhase, cluster_offset
from uavbs.learn.batch import Batch
from uavbs.learn.fisher import (
    FVP,
    PolicyJacobian,
    fisher_vector_product_analytic,
    fisher_vector_product_double_backprop,
    flat_params,
    masked_fvp,
)
from uavbs.learn.gae import compute_gae, next_state_values
from uavbs.learn.nets import (
    ValueNet,
    gaussian_entropy,
    gaussian_kl,
    gaussian_log_prob,
    make_policy,
    surrogate_output_gradient,
)
from uavbs.learn.precision import low_dtype, resolve_matmul
from uavbs.learn.sequences import Sequences, make_sequences, replay_outputs
from uavbs.learn.trust_region import conjugate_gradient, line_search, trust_region_step
from uavbs.learn.value_fit import fit_value


@dataclass
class UpdateStats:
    accepted: bool = False
    rejected_reason: str = ""
    nonfinite: bool = False  # rejected because a number it needed was NaN or infinite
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
    time_gradient: float = 0.0  # of time_policy: π_old and the surrogate's gradient
    time_cg: float = 0.0  # conjugate gradient and the step's curvature (the FVPs)
    time_line_search: float = 0.0
    aux_loss_before: float = 0.0  # the auxiliary phase's label MSE, before and after it
    aux_loss_after: float = 0.0
    aux_label_var: float = 0.0  # the MSE of the batch's mean label, the label error's reference
    aux_kl: float = 0.0  # the policy's mean KL across the auxiliary phase
    aux_posterior_nll: float = 0.0  # a histogram policy: its posterior's cross-entropy after it
    time_aux: float = 0.0
    fvp_matmul: str = ""  # the precisions that ran ("auto" resolved on this machine)
    value_matmul: str = ""

    def as_dict(self) -> dict[str, float | bool | str]:
        return asdict(self)


class TRPOLearner:
    """Both nets, the value optimiser and `update(batch)`; CPU, one process, no Ray.

    `version` counts the accepted updates: the weights' version that samplers are told.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        cfg: TRPOConfig,
        seed: int = 0,
        policy_dim: int | None = None,
        aux_columns: tuple[int, int] | None = None,
    ):
        """`aux_columns`: where the observation's privileged position and cluster centre start
        (`env.privileged_columns`), for the auxiliary labels of `cfg.aux_epochs`."""
        self.cfg = cfg
        self.version = 0
        self.fvp_matmul = resolve_matmul(cfg.fvp_matmul)
        self.value_matmul = resolve_matmul(cfg.value_matmul)
        with torch.random.fork_rng(devices=[]):  # the nets' init from `seed`; the process's
            torch.manual_seed(seed)  # global generator is left as it was
            self.policy = make_policy(obs_dim, act_dim, cfg, policy_dim)
            self.value = ValueNet(obs_dim, cfg)
        self.value_opt = FusedAdam(list(self.value.parameters()), lr=cfg.value_lr)
        self.generator = torch.Generator().manual_seed(
            seed + 1
        )  # the policy step's (FVP subsample)
        self.value_generator = torch.Generator().manual_seed(
            seed + 2
        )  # the value fit's minibatches
        self.aux: AuxiliaryPhase | None = None
        self.step_mask: torch.Tensor | None = None  # 1 on the parameters TRPO's step moves
        if cfg.aux_owns_cell:
            cell = {id(p) for p in self.policy.cell.parameters()}  # type: ignore[union-attr]
            self.step_mask = torch.cat(
                [
                    torch.full((p.numel(),), float(id(p) not in cell))
                    for p in self.policy.parameters()
                ]
            )
        if cfg.aux_epochs:
            if aux_columns is None or not self.policy.state_size:
                raise ValueError("trpo.aux_epochs needs a GRU policy and the privileged columns")
            self.aux_columns = aux_columns
            self.aux = AuxiliaryPhase(
                self.policy,  # type: ignore[arg-type]
                cfg.aux_epochs,
                cfg.aux_lr,
                cfg.aux_clone_weight,
                cfg.aux_minibatch_chunks,
                seed + 3,
                cfg.aux_posterior_weight,
                cfg.aux_clones_policy,
            )

    def update(self, batch: Batch) -> UpdateStats:
        cfg = self.cfg
        stats = UpdateStats(fvp_matmul=self.fvp_matmul, value_matmul=self.value_matmul)
        t0 = time.perf_counter()
        floats = {
            "observations": batch.obs,
            "actions": batch.actions,
            "log-probabilities": batch.log_probs,
            "rewards": batch.rewards,
            "next observations": batch.next_obs,
        }
        bad = next((name for name, x in floats.items() if not torch.isfinite(x).all()), None)
        seq = make_sequences(batch, cfg.bptt_length) if self.policy.state_size else None
        if seq is not None and not torch.isfinite(seq.state).all():
            bad = "policy states"
        if bad:
            stats.rejected_reason, stats.nonfinite = f"non-finite {bad} in the batch", True
            return stats
        with torch.no_grad():
            values = self.value(batch.obs)
            next_values = next_state_values(self.value, batch, values)
        adv_np, ret_np = compute_gae(
            batch.rewards.double().numpy(),
            values.double().numpy(),
            next_values.double().numpy(),
            batch.terminated.numpy(),
            batch.truncated.numpy(),
            batch.cut.numpy(),
            batch.env_ids.numpy(),
            cfg.gamma,
            cfg.gae_lambda,
            cfg.bootstrap_truncation,
        )
        adv = torch.as_tensor(adv_np, dtype=torch.float32)
        if cfg.value_target == "lambda_returns":  # TD(λ) targets: Â + V(s)
            ret_np = adv_np + values.double().numpy()
        returns = torch.as_tensor(ret_np, dtype=torch.float32)
        stats.advantage_mean = float(adv.mean())
        if cfg.normalize_advantages and adv.numel() > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        for name, x in (("advantages", adv), ("value targets", returns)):
            if not torch.isfinite(x).all():  # e.g. a value net that diverged
                stats.rejected_reason, stats.nonfinite = f"non-finite {name}", True
                return stats
        stats.time_gae = time.perf_counter() - t0

        # Given Â and R̂, the policy step and the value fit touch disjoint state (policy vs value
        # net, optimiser, generator), so they can run at once in two Python threads; torch's
        # threads stay as the process set them (docs/performance.md).
        self.value.update_stats(returns)
        low = low_dtype(self.value_matmul)

        def value_fit() -> tuple[float, float, float]:
            t = time.perf_counter()
            v, opt, gen = self.value, self.value_opt, self.value_generator
            before, after = fit_value(
                v,
                opt,
                batch.obs,
                returns,
                cfg.value_epochs,
                cfg.value_minibatch,
                gen,
                predictions=values,
                low=low,
            )
            return before, after, time.perf_counter() - t

        t1 = time.perf_counter()
        if cfg.concurrent_value_fit:
            with ThreadPoolExecutor(1, thread_name_prefix="uavbs-value-fit") as pool:
                fit = pool.submit(value_fit)
                self._policy_step(batch, adv, stats, seq)
                stats.time_policy = time.perf_counter() - t1
                before, after, stats.time_value = fit.result()
        else:
            self._policy_step(batch, adv, stats, seq)
            stats.time_policy = time.perf_counter() - t1
            before, after, stats.time_value = value_fit()
        stats.value_loss_before, stats.value_loss_after = before, after
        self._auxiliary_phase(batch, seq, stats)
        var = float(returns.var())
        stats.explained_variance = 1.0 - float((returns - values).var()) / var if var > 0 else 0.0
        if stats.accepted:
            self.version += 1
        return stats

    def _auxiliary_phase(self, batch: Batch, seq: Sequences | None, stats: UpdateStats) -> None:
        """After an accepted update, the GRU regresses the cluster's offset (`trpo.aux_epochs`)."""
        if self.aux is None or seq is None or not stats.accepted:
            return
        aux = self.aux.run(seq, cluster_offset(batch.obs, *self.aux_columns))
        stats.aux_loss_before, stats.aux_loss_after = aux.loss_before, aux.loss_after
        stats.aux_label_var, stats.aux_kl, stats.time_aux = aux.label_var, aux.kl, aux.time
        stats.aux_posterior_nll = aux.posterior_nll

    def _policy_step(
        self, batch: Batch, adv: torch.Tensor, stats: UpdateStats, seq: Sequences | None
    ) -> None:
        """The TRPO step on the policy; `seq`: a recurrent policy's sequences of `batch`."""
        cfg, policy = self.cfg, self.policy

        def outputs() -> tuple[torch.Tensor, torch.Tensor]:  # (μ, log σ) of the batch's rows
            return replay_outputs(policy, seq) if seq is not None else policy(batch.obs)

        t0 = time.perf_counter()
        old = flat_params(policy)
        low = low_dtype(self.fvp_matmul)
        jac = None
        if cfg.fvp == "analytic":  # one forward at θ_old: π_old, the gradient and the FVP cache
            jac = PolicyJacobian(policy, batch.obs, low)
            mu_old, ls_old = jac.mean, jac.log_std
            surrogate, g_mu, g_ls = surrogate_output_gradient(
                mu_old, ls_old, batch.actions, batch.log_probs, adv
            )
            g = jac.vjp(g_mu, g_ls * jac.free)  # the clamp passes the gradient only inside
        else:  # autograd, as sb3-contrib does
            params = list(policy.parameters())
            mu, ls = outputs()
            mu_old, ls_old = mu.detach(), ls.detach()
            surrogate = (
                torch.exp(gaussian_log_prob(mu, ls, batch.actions) - batch.log_probs) * adv
            ).mean()
            g = torch.cat([x.reshape(-1) for x in torch.autograd.grad(surrogate, params)])
        stats.entropy = float(gaussian_entropy(ls_old).mean())
        stats.policy_std = float(torch.exp(ls_old).mean())

        def surrogate_and_kl() -> tuple[float, float]:
            with torch.no_grad():
                mu, ls = outputs()
                ratio = torch.exp(gaussian_log_prob(mu, ls, batch.actions) - batch.log_probs)
                return float((ratio * adv).mean()), float(
                    gaussian_kl(mu_old, ls_old, mu, ls).mean()
                )

        stats.grad_norm = float(g.norm())
        t1 = time.perf_counter()
        stats.time_gradient = t1 - t0
        if not torch.isfinite(g).all():
            stats.rejected_reason, stats.nonfinite = "non-finite policy gradient", True
            return
        fvp = self._fvp(batch, seq, jac, low)
        if self.step_mask is not None:  # the step in the subspace of the moved parameters: P F P
            g, fvp = g * self.step_mask, masked_fvp(fvp, self.step_mask)
        x = conjugate_gradient(fvp, g, cfg.cg_iters, cfg.cg_damping, cfg.cg_residual_tol)
        # the step length uses the damped curvature xᵀ(F + damping·I)x, as CG does
        fx = fvp(x) + cfg.cg_damping * x
        t2 = time.perf_counter()
        stats.time_cg = t2 - t1
        if not (torch.isfinite(x).all() and torch.isfinite(fx).all()):
            stats.rejected_reason, stats.nonfinite = (
                "non-finite curvature (CG solution or FVP)",
                True,
            )
            return
        step = trust_region_step(x, fx, cfg.max_kl)
        if step is None:
            stats.rejected_reason = "xᵀFx not positive"
            return
        stats.expected_improvement = float(g @ step)
        result = line_search(
            policy,
            old,
            step,
            surrogate_and_kl,
            float(surrogate.detach()),
            cfg.max_kl,
            cfg.backtrack_coef,
            cfg.backtrack_iters,
        )
        stats.time_line_search = time.perf_counter() - t2
        stats.accepted, stats.line_search_steps, stats.step_frac = (
            result.accepted,
            result.steps,
            result.step_frac,
        )
        stats.expected_improvement *= result.step_frac
        if result.accepted:
            stats.kl, stats.actual_improvement = result.kl, result.surrogate_gain
        else:
            stats.rejected_reason = "line search found no step"

    def _fvp(
        self,
        batch: Batch,
        seq: Sequences | None,
        jac: PolicyJacobian | None,
        low: torch.dtype | None,
    ) -> FVP:
        """The Fisher-vector product on the batch's states, or on a random `fvp_fraction` of them
        (at least `fvp_min_states`); a recurrent policy's subsample is of whole chunks."""
        cfg, policy, n = self.cfg, self.policy, batch.obs.shape[0]
        k = min(n, max(cfg.fvp_min_states, int(cfg.fvp_fraction * n)))
        if seq is not None:
            c = seq.index.shape[1]
            chunks = min(c, -(-k * c // n))
            if chunks < c:
                seq = seq.take(torch.randperm(c, generator=self.generator)[:chunks])
            return fisher_vector_product_double_backprop(
                policy, None, lambda: replay_outputs(policy, seq)
            )
        obs = batch.obs[torch.randperm(n, generator=self.generator)[:k]] if k < n else batch.obs
        if cfg.fvp == "analytic":
            return fisher_vector_product_analytic(
                policy, obs, low, jac if obs is batch.obs else None
            )
        return fisher_vector_product_double_backprop(policy, obs)

    def policy_state(self) -> dict[str, torch.Tensor]:
        """A copy of the policy's weights, for the samplers."""
        return {k: v.detach().clone() for k, v in self.policy.state_dict().items()}

    def state_dict(self) -> dict[str, Any]:
        """Nets, optimiser, generators and version: tensors and plain values (`weights_only` loads)."""
        return {
            "policy": self.policy.state_dict(),
            "value": self.value.state_dict(),
            "value_opt": self.value_opt.state_dict(),
            "generator": self.generator.get_state(),
            "value_generator": self.value_generator.get_state(),
            "version": self.version,
        } | ({"aux": self.aux.state_dict()} if self.aux is not None else {})

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        if "value_generator" not in sd:
            raise ValueError(
                "learner state: no 'value_generator' (a checkpoint of an older uavbs version)"
            )
        self.policy.load_state_dict(sd["policy"])
        self.value.load_state_dict(sd["value"])
        self.value_opt.load_state_dict(sd["value_opt"])
        self.generator.set_state(sd["generator"])
        self.value_generator.set_state(sd["value_generator"])
        self.version = int(sd["version"])
        if self.aux is not None:
            if "aux" not in sd:
                raise ValueError(
                    "learner state: no 'aux' (trpo.aux_epochs is on, the state had it off)"
                )
            self.aux.load_state_dict(sd["aux"])
