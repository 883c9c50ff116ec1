"""A learned histogram filter: a recurrent cell whose state is a log-posterior over a grid of the
cluster centre's offset from the start, with a measurement model it learns (`trpo.policy:
histogram`).

The structure is the Bayes filter's (`uavbs.sim.belief`): evidence adds up per cell, slot by slot,
and a cell's evidence depends on the RSS only through the UAV's distance to the cell. What the
filter computes from the radio model, the cell learns: a slot adds to cell k

    ℓ_t(k) = Σ_j a_j(z_t)·b_j(‖g_k − p_t‖),

where z_t is the slot's RSS and altitude, a(·) an MLP, b_j the hat functions of linear
interpolation between J knots of the distance, g_k the cell's offset from the start and p_t the
UAV's (its odometry), all in units of the half width L. So ℓ_t is the MLP's J values read as a
function of the distance, piecewise linear: the learned counterpart of the filter's
log N(y; μ(r, h), s(r, h)²). The posterior is softmax(prior + Σ_t ℓ_t) with a learned prior.
The trunk reads its mean relative to the UAV, its spread, the expected range and the slot's
input; with `mode`, also its most likely cell relative to the UAV and the heading to it. A
posterior that is still a ring round the start has its mean on the start, and no side to turn
to; its mode picks one, as the Bayes filter policy's does.
"""

from __future__ import annotations

import itertools

import torch
from torch import nn

ODOMETRY = 5  # the policy input's last columns: displacement (x, y)/L, altitude, wall event (x, y)
SPAN = 2.0  # the grid covers offsets in [−SPAN, SPAN]² (units of L): any two points of the square
LABEL_COLUMNS = (0, 1, 3)  # the summary's estimates of the cluster's offset (x, y) and range
REACH = 2.9  # the knots span distances [0, REACH] (the square's diagonal is 2√2 ≈ 2.83)


def interpolate(values: torch.Tensor, r: torch.Tensor, step: float) -> torch.Tensor:
    """Σ_j v_j·b_j(r) [..., C]: values [..., J] at knots r_j = j·step, linear between them and
    constant beyond the last, at distances r [..., C] ≥ 0. With u = r/step, i = ⌊u⌋ and f = u − i:
    v_i + f·(v_{i+1} − v_i)."""
    knots = values.shape[-1]
    u = (r / step).clamp(max=knots - 1)
    i = u.floor().clamp(max=knots - 2)
    f, i = u - i, i.long()
    lo, hi = values.gather(-1, i), values.gather(-1, i + 1)
    return lo + f * (hi - lo)


class HistogramCell(nn.Module):
    """State [..., C + D]: the accumulated evidence Σ_t ℓ_t over the C = cells² cells (shifted so
    that its maximum is 0) and the latest input x_t (D values, for the summary's odometry)."""

    def __init__(
        self, input_dim: int, cells: int, basis: int, hidden: tuple[int, ...], mode: bool = False
    ):
        super().__init__()
        if input_dim <= ODOMETRY:
            raise ValueError(
                f"a histogram cell reads the RSS and the odometry ({ODOMETRY} columns); the "
                f"policy input has {input_dim}"
            )
        self.input_dim, self.rss_dim = input_dim, input_dim - ODOMETRY
        layers: list[nn.Module] = []
        for a, b in itertools.pairwise((self.rss_dim + 1, *hidden)):
            layers += [nn.Linear(a, b), nn.Tanh()]
        out = nn.Linear(hidden[-1], basis)
        # ℓ ≡ 0 at first: the evidence stays flat until the likelihood learns to tell cells apart.
        # Random weights would pile 500 slots of noise into a posterior peaked at random cells,
        # where the softmax saturates and the gradient through it vanishes.
        nn.init.zeros_(out.weight)
        nn.init.zeros_(out.bias)
        self.likelihood = nn.Sequential(*layers, out)
        g = (torch.arange(cells) + 0.5) / cells * 2 * SPAN - SPAN
        gx, gy = torch.meshgrid(g, g, indexing="xy")
        self.register_buffer("grid", torch.stack([gx.reshape(-1), gy.reshape(-1)], 1))  # [C, 2]
        self.knot_step = REACH / (basis - 1)
        self.prior = nn.Parameter(torch.zeros(cells * cells))
        self.side, self.cells = cells, cells * cells
        self.mode, self.half_cell = mode, SPAN / cells  # half a cell's width (units of L)
        self.state_size = self.cells + input_dim
        self.feature_size = 4 + 4 * mode + input_dim

    def distances(self, x: torch.Tensor) -> torch.Tensor:
        """‖g_k − p‖ [..., C]: every cell's distance from the UAV, p the odometry of x [..., D]."""
        p = x[..., -ODOMETRY : -ODOMETRY + 2]
        return torch.linalg.vector_norm(self.grid - p.unsqueeze(-2), dim=-1)

    def log_likelihood(self, x: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """ℓ(k) = Σ_j a_j(z)·b_j(r_k) [..., C] of inputs x [..., D] at the cells' distances r
        [..., C]; z = (RSS, altitude)."""
        z = torch.cat([x[..., : self.rss_dim], x[..., -3:-2]], -1)
        return interpolate(self.likelihood(z), r, self.knot_step)

    def forward(self, x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The next state of inputs x [B, D] from `state` [B, C + D]."""
        return self.step(x, state)[0]

    def step(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(the next state, its summary) of inputs x [B, D] from `state` [B, C + D], the cells'
        distances computed once: the evidence plus ℓ, shifted so that each row's maximum is 0
        (the posterior is unchanged), and x."""
        r = self.distances(x)
        s = state[..., : self.cells] + self.log_likelihood(x, r)
        s = s - s.detach().amax(-1, keepdim=True)
        return torch.cat([s, x], -1), self.posterior_summary(s, x, r)

    def summary(self, state: torch.Tensor) -> torch.Tensor:
        """`posterior_summary` of a state [..., C + D]."""
        x = state[..., self.cells :]
        return self.posterior_summary(state[..., : self.cells], x, self.distances(x))

    def posterior_summary(
        self, evidence: torch.Tensor, x: torch.Tensor, r: torch.Tensor
    ) -> torch.Tensor:
        """[..., 4 + D] (with `mode`, 8 + D): of w = softmax(prior + evidence), the posterior mean
        of the offset minus the UAV's (2), its spread √(var_x + var_y), the expected range
        Σ_k w_k·r_k; with `mode`, the most likely cell's offset minus the UAV's, d = g_k* − p (2),
        and the heading d / max(‖d‖, half a cell) (2, a unit vector until near the cell's centre;
        no gradient passes the argmax); and the input x."""
        logits = self.prior + evidence
        w = torch.softmax(logits, -1)
        mean = w @ self.grid
        var = (w @ self.grid**2 - mean**2).sum(-1, keepdim=True)
        spread = var.clamp_min(1e-6).sqrt()
        rng = (w * r).sum(-1, keepdim=True)
        p = x[..., -ODOMETRY : -ODOMETRY + 2]
        parts = [mean - p, spread, rng]
        if self.mode:
            d = self.mode_offset(logits, p)
            norm = torch.linalg.vector_norm(d, dim=-1, keepdim=True)
            parts += [d, d / norm.clamp_min(self.half_cell)]
        return torch.cat([*parts, x], -1)

    def mode_offset(self, logits: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """d = g_k* − p [..., 2]: the most likely cell k* = argmax_k logits_k (the log-posterior
        up to a constant, [..., C]) relative to the UAV's odometry p [..., 2]; no gradient passes
        the argmax."""
        return self.grid[logits.detach().argmax(-1)] - p

    def replay(self, x: torch.Tensor, state: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        """The summaries [L, C', 4 + D] of C' sequences of L inputs x [L, C', D] from `state`
        [C', C + D]; `keep` [L, C'] is 0 where a slot starts an episode (its evidence restarts)."""
        evidence, r = self.replay_evidence(x, state, keep)
        return self.posterior_summary(evidence, x, r)

    def replay_evidence(
        self, x: torch.Tensor, state: torch.Tensor, keep: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(the evidence [L, C', C], the cells' distances [L, C', C]) after each slot of `replay`'s
        sequences. No loop in time: with Λ_t = Σ_{s≤t} ℓ_s and ρ(t) the last restart at or before
        t, the evidence is Λ_t − Λ_{ρ(t)−1}, or state + Λ_t before any restart (each row differs
        from the stepped state by a constant, which leaves the posterior unchanged)."""
        r = self.distances(x)
        ll = self.log_likelihood(x, r)
        steps = torch.arange(x.shape[0]).unsqueeze(1)
        last = torch.cummax(torch.where(keep == 0, steps, -1), 0).values  # ρ(t), −1: none yet
        total = torch.cat([torch.zeros_like(ll[:1]), torch.cumsum(ll, 0)])  # Λ_{t−1}, t = 0..L
        before = total.gather(0, last.clamp_min(0).unsqueeze(-1).expand_as(ll))  # Λ_{ρ(t)−1}
        carried = (last < 0).unsqueeze(-1) * state[..., : self.cells]
        return total[1:] - before + carried, r

    def log_posterior(self, evidence: torch.Tensor) -> torch.Tensor:
        """log w = log softmax(prior + evidence) [..., C]."""
        return torch.log_softmax(self.prior + evidence, -1)

    def cell_weights(self, offset: torch.Tensor) -> torch.Tensor:
        """[..., C]: an offset from the start [..., 2] (units of L) spread over the four nearest
        cell centres by bilinear weights (clamped to the grid), the target of the posterior. With
        u = (o + S)·n/(2S) − ½ per axis, i = ⌊u⌋ and f = u − i, cell (i, j) gets (1 − f_x)(1 − f_y),
        (i + 1, j) f_x(1 − f_y), and so on."""
        n = self.side
        u = ((offset + SPAN) * n / (2 * SPAN) - 0.5).clamp(0, n - 1)
        i = u.floor().clamp(max=n - 2)
        f, i = u - i, i.long()
        weights = torch.zeros(*offset.shape[:-1], self.cells, dtype=offset.dtype)
        for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
            wx = f[..., 0] if dx else 1 - f[..., 0]
            wy = f[..., 1] if dy else 1 - f[..., 1]
            flat = (i[..., 1] + dy) * n + i[..., 0] + dx  # the grid is row-major in y
            weights.scatter_add_(-1, flat.unsqueeze(-1), (wx * wy).unsqueeze(-1))
        return weights
