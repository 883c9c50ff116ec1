"""Policy and value networks of SPEC §5 (the paper's 400-300 tanh nets)."""

from __future__ import annotations

import itertools

import torch
from torch import nn

from uavbs.config import TRPOConfig

_ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}


def mlp(sizes: list[int], activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(sizes):
        layers += [nn.Linear(a, b), _ACTIVATIONS[activation]()]
    return nn.Sequential(*layers)


class GaussianPolicy(nn.Module):
    """Diagonal Gaussian π(a|s) = N(μ(s), diag σ(s)²): a shared trunk, a mean head and a
    state-dependent log-std head, clamped to [log_std_min, log_std_max]."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: TRPOConfig):
        super().__init__()
        self.trunk = mlp([obs_dim, *cfg.hidden_sizes], cfg.activation)
        self.mean = nn.Linear(cfg.hidden_sizes[-1], act_dim)
        self.log_std = nn.Linear(cfg.hidden_sizes[-1], act_dim)
        self.log_std_min, self.log_std_max = cfg.log_std_min, cfg.log_std_max
        # Small heads: the first policy is near N(0, I), whatever the observation scale.
        for head in (self.mean, self.log_std):
            nn.init.normal_(head.weight, std=0.01)
            nn.init.zeros_(head.bias)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.trunk(obs)
        return self.mean(z), self.log_std(z).clamp(self.log_std_min, self.log_std_max)


class ValueNet(nn.Module):
    """V(s): the same trunk shape and a scalar head."""

    def __init__(self, obs_dim: int, cfg: TRPOConfig):
        super().__init__()
        self.body = nn.Sequential(mlp([obs_dim, *cfg.hidden_sizes], cfg.activation),
                                  nn.Linear(cfg.hidden_sizes[-1], 1))  # fmt: skip

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(obs).squeeze(-1)


def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """log N(a; μ, σ²) summed over action dimensions."""
    z = (actions - mean) * torch.exp(-log_std)
    return (-0.5 * z * z - log_std - 0.5 * torch.log(torch.tensor(2 * torch.pi, dtype=mean.dtype))).sum(-1)


def gaussian_kl(mu0: torch.Tensor, ls0: torch.Tensor, mu1: torch.Tensor, ls1: torch.Tensor) -> torch.Tensor:
    """KL(N0 ‖ N1) per state = Σ_i [ls1 − ls0 + (σ0² + (μ0 − μ1)²) / (2σ1²) − 1/2]."""
    return (ls1 - ls0 + (torch.exp(2 * ls0) + (mu0 - mu1) ** 2) / (2 * torch.exp(2 * ls1)) - 0.5).sum(-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """H = Σ_i (ls_i + ½·log(2πe)) per state."""
    return (log_std + 0.5 * (1.0 + torch.log(torch.tensor(2 * torch.pi, dtype=log_std.dtype)))).sum(-1)
