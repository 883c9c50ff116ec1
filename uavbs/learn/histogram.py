"""A learned histogram filter: a recurrent cell whose state is a log-posterior over a grid of the
cluster centre's offset from the start, with a measurement model it learns (`trpo.policy:
histogram`).

The structure is the Bayes filter's (`uavbs.sim.belief`): evidence adds up per cell, slot by slot,
and a cell's evidence depends on the RSS only through the UAV's distance to the cell. What the
filter computes from the radio model, the cell learns: a slot adds to cell k

    ℓ_t(k) = Σ_j a_j(z_t)·b_j(‖g_k − p_t‖),

where z_t is the slot's RSS and altitude, a(·) an MLP, b_j fixed Gaussian bumps of the distance,
g_k the cell's offset from the start and p_t the UAV's (its odometry), all in units of the half
width L. The posterior is softmax(prior + Σ_t ℓ_t) with a learned prior. The trunk reads its
mean relative to the UAV, its spread, the expected range and the slot's input.
"""

from __future__ import annotations

import torch
from torch import nn

ODOMETRY = 5  # the policy input's last columns: displacement (x, y)/L, altitude, wall event (x, y)
SPAN = 2.0  # the grid covers offsets in [−SPAN, SPAN]² (units of L): any two points of the square
REACH = 2.9  # the bumps' centres span distances [0, REACH] (the square's diagonal is 2√2 ≈ 2.83)


def radial_basis(r: torch.Tensor, centres: torch.Tensor, width: float) -> torch.Tensor:
    """b_j(r) = exp(−½·((r − c_j)/w)²), [..., J] for distances r [...]."""
    return torch.exp(-0.5 * ((r.unsqueeze(-1) - centres) / width) ** 2)


class HistogramCell(nn.Module):
    """State [..., C + D]: the accumulated evidence Σ_t ℓ_t over the C = cells² cells (shifted so
    that its maximum is 0) and the latest input x_t (D values, for the summary's odometry)."""

    def __init__(self, input_dim: int, cells: int, basis: int, hidden: tuple[int, ...]):
        super().__init__()
        if input_dim <= ODOMETRY:
            raise ValueError(
                f"a histogram cell reads the RSS and the odometry ({ODOMETRY} columns); the "
                f"policy input has {input_dim}"
            )
        self.input_dim, self.rss_dim = input_dim, input_dim - ODOMETRY
        layers: list[nn.Module] = []
        for a, b in zip((self.rss_dim + 1, *hidden), hidden, strict=False):
            layers += [nn.Linear(a, b), nn.Tanh()]
        out = nn.Linear(hidden[-1], basis)
        nn.init.normal_(out.weight, std=0.01)  # a near-flat first posterior
        nn.init.zeros_(out.bias)
        self.likelihood = nn.Sequential(*layers, out)
        g = (torch.arange(cells) + 0.5) / cells * 2 * SPAN - SPAN
        gx, gy = torch.meshgrid(g, g, indexing="xy")
        self.register_buffer("grid", torch.stack([gx.reshape(-1), gy.reshape(-1)], 1))  # [C, 2]
        self.register_buffer("centres", torch.linspace(0.0, REACH, basis))
        self.width = REACH / (basis - 1)
        self.prior = nn.Parameter(torch.zeros(cells * cells))
        self.cells = cells * cells
        self.state_size = self.cells + input_dim
        self.feature_size = 4 + input_dim

    def distances(self, x: torch.Tensor) -> torch.Tensor:
        """‖g_k − p‖ [..., C]: every cell's distance from the UAV, p the odometry of x [..., D]."""
        p = x[..., -ODOMETRY : -ODOMETRY + 2]
        return torch.linalg.vector_norm(self.grid - p.unsqueeze(-2), dim=-1)

    def log_likelihood(self, x: torch.Tensor) -> torch.Tensor:
        """ℓ(k) = Σ_j a_j(z)·b_j(‖g_k − p‖) [..., C] of inputs x [..., D]; z = (RSS, altitude)."""
        z = torch.cat([x[..., : self.rss_dim], x[..., -3:-2]], -1)
        b = radial_basis(self.distances(x), self.centres, self.width)
        return (b @ self.likelihood(z).unsqueeze(-1)).squeeze(-1)

    def accumulate(self, evidence: torch.Tensor, ll: torch.Tensor) -> torch.Tensor:
        """evidence + ℓ, shifted so that each row's maximum is 0 (the posterior is unchanged)."""
        s = evidence + ll
        return s - s.detach().amax(-1, keepdim=True)

    def forward(self, x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The next state of inputs x [B, D] from `state` [B, C + D]."""
        return torch.cat([self.accumulate(state[..., : self.cells], self.log_likelihood(x)), x], -1)

    def summary(self, state: torch.Tensor) -> torch.Tensor:
        """[..., 4 + D]: the posterior mean of the offset minus the UAV's (2), its spread
        √(var_x + var_y), the expected range E‖g − p‖ and the latest input x."""
        evidence, x = state[..., : self.cells], state[..., self.cells :]
        w = torch.softmax(self.prior + evidence, -1)
        mean = w @ self.grid
        var = (w @ self.grid**2 - mean**2).sum(-1, keepdim=True)
        spread = var.clamp_min(1e-6).sqrt()
        rng = (w * self.distances(x)).sum(-1, keepdim=True)
        return torch.cat([mean - x[..., -ODOMETRY : -ODOMETRY + 2], spread, rng, x], -1)

    def replay(self, x: torch.Tensor, state: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        """The states [L, C', C + D] of C' sequences of L inputs x [L, C', D] from `state`
        [C', C + D]; `keep` [L, C'] is 0 where a slot starts an episode (its evidence restarts).
        Every slot's ℓ_t is computed at once; only the sum runs in time."""
        ll = self.log_likelihood(x)
        s, out = state[..., : self.cells], []
        for t in range(x.shape[0]):
            s = self.accumulate(s * keep[t].unsqueeze(-1), ll[t])
            out.append(s)
        return torch.cat([torch.stack(out), x], -1)
