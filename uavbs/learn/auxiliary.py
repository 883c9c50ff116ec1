"""The auxiliary phase of a recurrent policy (`trpo.aux_epochs`): after each TRPO update, the
GRU and a linear head regress a privileged label from the GRU's state, while a KL penalty keeps
the policy's outputs where the update left them (the auxiliary phase of phasic policy gradient,
Cobbe et al. 2021). The label is the cluster's offset from the UAV, which the critic's
privileged inputs hold in training, and its length; the policy never reads them, so the GRU learns to estimate it
from the RSS and the odometry alone. A policy whose state is a posterior over cells (the histogram
filter) is also fitted by the cross-entropy of its posterior at the true cell."""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from torch import nn

from uavbs.learn.adam import FusedAdam
from uavbs.learn.nets import GRUGaussianPolicy, gaussian_kl
from uavbs.learn.sequences import Sequences


def cluster_offset(obs: torch.Tensor, position: int, center: int) -> torch.Tensor:
    """[N, 3] (c − p, ‖c − p‖): the cluster centre minus the UAV's horizontal position, and its
    length, in units of the half width L, from the privileged columns `position` (x, y
    normalised to [−1, 1], i.e. p/L) and `center` (c/L) of the observation. The range is in the
    RSS of a single slot; the bearing needs slots flown apart."""
    d = obs[:, center : center + 2] - obs[:, position : position + 2]
    return torch.cat([d, d.norm(dim=1, keepdim=True)], dim=1)


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(1/|M|)·Σ_{t∈M} ‖pred_t − target_t‖² over the slots where `mask` is true."""
    err = (pred - target)[mask]
    return (err * err).sum() / mask.sum().clamp_min(1)


def posterior_nll(log_w: torch.Tensor, cells: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(1/|M|)·Σ_{t∈M} −Σ_k t_k·log w_k: the cross-entropy of posteriors log w [N, K] at target
    weights t [N, K] (rows summing to 1) over the slots where `mask` is true. Its gradient in the
    logits is w − t, which does not vanish where w is sure of a wrong cell."""
    return -(cells[mask] * log_w[mask]).sum() / mask.sum().clamp_min(1)


def label_variance(labels: torch.Tensor) -> float:
    """(1/N)·Σ_n ‖y_n − ȳ‖²: the MSE of predicting every label by the mean of the batch, the
    reference of the label error on the same states (1 − loss/this is the head's R²)."""
    return float(((labels - labels.mean(0)) ** 2).sum(1).mean())


@dataclass
class AuxStats:
    loss_before: float = 0.0  # the MSE of the label over the batch before and after the phase
    loss_after: float = 0.0
    posterior_nll: float = 0.0  # a histogram policy: −Σ_k t_k·log w_k per slot after the phase
    label_var: float = 0.0  # the MSE of the batch's mean label: the loss of knowing nothing
    kl: float = 0.0  # mean KL(π before ‖ π after) over the batch's slots
    time: float = 0.0


class AuxiliaryPhase:
    """The label head, its optimiser (over the recurrent cell and the head, and with
    `clones_policy` the rest of the policy) and `run(seq, labels)`."""

    def __init__(
        self,
        policy: GRUGaussianPolicy,
        epochs: int,
        lr: float,
        clone_weight: float,
        minibatch_chunks: int,
        seed: int,
        posterior_weight: float = 0.0,
        clones_policy: bool = False,
    ):
        self.policy, self.epochs = policy, epochs
        self.clone_weight, self.minibatch_chunks = clone_weight, minibatch_chunks
        # the posterior's cross-entropy, for a policy that has one (the histogram filter)
        self.posterior_weight = posterior_weight if hasattr(policy, "replay_posterior") else 0.0
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.head = nn.Linear(policy.recurrent_size, 3)
        # a state that estimates the labels itself: the head starts by reading them
        columns = getattr(policy, "label_columns", None)
        if columns is not None:
            with torch.no_grad():
                self.head.weight.zero_()
                self.head.bias.zero_()
                self.head.weight[torch.arange(3), torch.tensor(columns)] = 1.0
        params = [*policy.cell.parameters(), *self.head.parameters()]
        if clones_policy:  # the trunk and the heads, which the KL term alone reaches
            cell = {id(p) for p in policy.cell.parameters()}
            params += [p for p in policy.parameters() if id(p) not in cell]
        self.opt = FusedAdam(params, lr=lr)
        self.generator = torch.Generator().manual_seed(seed + 1)

    def _outputs(
        self, seq: Sequences
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(μ, log σ, label prediction, log-posterior or None) on every slot of `seq`, flat over
        [L·C] (padding too)."""
        log_w = None
        if self.posterior_weight:
            h, log_w = self.policy.replay_posterior(seq.obs, seq.state, seq.keep)  # type: ignore[attr-defined]
            log_w = log_w.reshape(-1, log_w.shape[-1])
        else:
            h = self.policy.replay(seq.obs, seq.state, seq.keep)
        h = h.reshape(-1, self.policy.recurrent_size)
        mu, ls = self.policy.heads(h)
        return mu, ls, self.head(h), log_w

    def run(self, seq: Sequences, labels: torch.Tensor) -> AuxStats:
        """`epochs` passes of Adam over minibatches of chunks on MSE + β·KL(π_ref ‖ π) (+ the
        posterior's cross-entropy), where π_ref is the policy on entry; `labels` [N, 3] per batch
        row."""
        t0 = time.perf_counter()
        stats = AuxStats()
        index = seq.index.reshape(-1)
        mask = index >= 0
        target = torch.zeros(index.shape[0], labels.shape[1])
        target[mask] = labels[index[mask]]
        cells = None
        if self.posterior_weight:
            obs = seq.obs.reshape(index.shape[0], -1)
            cells = self.policy.posterior_target(obs, target[:, :2])  # type: ignore[attr-defined]

        def loss_of(slots: torch.Tensor, m: torch.Tensor, outputs: tuple) -> torch.Tensor:
            mu, ls, pred, log_w = outputs
            kl = gaussian_kl(mu_ref[slots][m], ls_ref[slots][m], mu[m], ls[m]).mean()
            loss = masked_mse(pred, target[slots], m) + self.clone_weight * kl
            if cells is not None:
                loss = loss + self.posterior_weight * posterior_nll(log_w, cells[slots], m)
            return loss

        with torch.no_grad():
            mu_ref, ls_ref, pred, _ = self._outputs(seq)
            stats.loss_before = float(masked_mse(pred, target, mask))
            stats.label_var = label_variance(labels)
        length, chunks = seq.index.shape
        flat = torch.arange(length * chunks).view(length, chunks)
        for _ in range(self.epochs):
            perm = torch.randperm(chunks, generator=self.generator)
            for part in perm.split(self.minibatch_chunks):
                slots = flat[:, part].reshape(-1)
                loss = loss_of(slots, mask[slots], self._outputs(seq.take(part)))
                params = self.opt.params
                grads = torch.autograd.grad(loss, params, allow_unused=True)
                for p, g in zip(params, grads, strict=True):
                    p.grad = torch.zeros_like(p) if g is None else g
                self.opt.step()
        with torch.no_grad():
            mu, ls, pred, log_w = self._outputs(seq)
            stats.loss_after = float(masked_mse(pred, target, mask))
            stats.kl = float(gaussian_kl(mu_ref[mask], ls_ref[mask], mu[mask], ls[mask]).mean())
            if cells is not None:
                stats.posterior_nll = float(posterior_nll(log_w, cells, mask))
        stats.time = time.perf_counter() - t0
        return stats

    def state_dict(self) -> dict:
        return {
            "head": self.head.state_dict(),
            "opt": self.opt.state_dict(),
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, sd: dict) -> None:
        self.head.load_state_dict(sd["head"])
        self.opt.load_state_dict(sd["opt"])
        self.generator.set_state(sd["generator"])
