"""Policy and value networks of spec §5 (the paper's 400-300 tanh nets)."""

from __future__ import annotations

import itertools

import torch
from torch import nn

from uavbs.config import TRPOConfig
from uavbs.learn.histogram import LABEL_COLUMNS, ODOMETRY, HistogramCell

_ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}


def trunk_activation(trunk: nn.Sequential) -> str:
    """ "tanh" or "relu": the one activation of a trunk, for the hand-written gradients and
    Fisher-vector products (`fisher.PolicyJacobian`, `value_fit`), which implement exactly these
    two. Any other is refused, not treated as one of them."""
    acts = {type(m) for m in trunk if not isinstance(m, nn.Linear)}
    names = [name for name in ("tanh", "relu") if acts == {_ACTIVATIONS[name]}]
    if not names:
        found = ", ".join(sorted(c.__name__ for c in acts)) or "none"
        raise NotImplementedError(
            f"hand-written gradients implement a trunk of tanh or of relu only (found: {found})"
        )
    return names[0]


def mlp(sizes: list[int], activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(sizes):
        layers += [nn.Linear(a, b), _ACTIVATIONS[activation]()]
    return nn.Sequential(*layers)


def orthogonal_init(trunk: nn.Sequential, head: nn.Linear, head_gain: float) -> None:
    """Orthogonal weights (gain √2 in the trunk, `head_gain` in the head) and zero biases."""
    for layer in [*(m for m in trunk if isinstance(m, nn.Linear)), head]:
        nn.init.orthogonal_(layer.weight, gain=head_gain if layer is head else 2**0.5)
        nn.init.zeros_(layer.bias)


class FreeLogStd(nn.Module):
    """A log-std that does not depend on the state: one learned value per action dimension."""

    def __init__(self, act_dim: int):
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(act_dim))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.bias.expand(z.shape[0], -1)


class GaussianPolicy(nn.Module):
    """Diagonal Gaussian π(a|s) = N(μ(s), diag σ(s)²): a shared trunk, a mean head and a
    log-std head, clamped to [log_std_min, log_std_max]. The log-std head is a linear layer
    on the trunk (`log_std: state`, the paper's) or a free vector (`log_std: parameter`).
    `input_dim` < `obs_dim`: the policy sees only the observation's first `input_dim` values
    (the rest is for a privileged critic, `env.critic_position`)."""

    state_size = 0  # no memory: `step` passes its (empty) state through

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        cfg: TRPOConfig,
        input_dim: int | None = None,
        trunk_input: int | None = None,
    ):
        super().__init__()
        self.input_dim = input_dim or obs_dim
        self.trunk = mlp([trunk_input or self.input_dim, *cfg.hidden_sizes], cfg.activation)
        self.mean = nn.Linear(cfg.hidden_sizes[-1], act_dim)
        self.log_std: nn.Module = (
            nn.Linear(cfg.hidden_sizes[-1], act_dim)
            if cfg.log_std == "state"
            else FreeLogStd(act_dim)
        )
        self.log_std_min, self.log_std_max = cfg.log_std_min, cfg.log_std_max
        # Small heads: the first policy is near N(0, I), whatever the observation scale.
        if cfg.init == "orthogonal":
            orthogonal_init(self.trunk, self.mean, 0.01)
        for head in (self.mean, self.log_std):
            if isinstance(head, nn.Linear) and not (cfg.init == "orthogonal" and head is self.mean):
                nn.init.normal_(head.weight, std=0.01)
            nn.init.zeros_(head.bias)
        nn.init.constant_(self.log_std.bias, cfg.log_std_init)

    def policy_input(self, obs: torch.Tensor) -> torch.Tensor:
        return obs if obs.shape[-1] == self.input_dim else obs[..., : self.input_dim]

    def heads(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(μ, clamped log σ) of the trunk's input `features`."""
        z = self.trunk(features)
        return self.mean(z), self.log_std(z).clamp(self.log_std_min, self.log_std_max)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.heads(self.policy_input(obs))

    def initial_state(self, n: int) -> torch.Tensor:
        """The state of `n` envs at an episode start: [n, state_size] zeros."""
        return torch.zeros(n, self.state_size)

    def step(
        self, obs: torch.Tensor, state: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(μ, log σ, the next state) of one slot of a batch of envs."""
        return *self(obs), state


class GRUGaussianPolicy(GaussianPolicy):
    """π(a | o_1..t): h_t = GRU(o_t, h_{t−1}), h_0 = 0 at an episode start, then the trunk and heads
    of `GaussianPolicy` on h_t. The GRU keeps PyTorch's initialisation."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: TRPOConfig, input_dim: int | None = None):
        super().__init__(obs_dim, act_dim, cfg, input_dim, trunk_input=cfg.recurrent_size)
        self.recurrent_size = self.state_size = cfg.recurrent_size
        self.cell: nn.Module = nn.GRUCell(self.input_dim, cfg.recurrent_size)

    def advance(self, x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The next state of a batch of envs from the policy's input `x`."""
        return self.cell(x, state)

    def features(self, state: torch.Tensor) -> torch.Tensor:
        """What the trunk reads of a state: h_t, [..., recurrent_size]."""
        return state

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise TypeError("a recurrent policy acts on a state: call step(obs, state)")

    def step(
        self, obs: torch.Tensor, state: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        s = self.advance(self.policy_input(obs), state)
        return *self.heads(self.features(s)), s

    def replay(self, obs: torch.Tensor, state: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        """The features h_t of C sequences of L slots, [L, C, recurrent_size], from `state` [C, S]:
        s_t = cell(o_t, keep_t·s_{t−1}), where `keep` [L, C] is 0 at an episode's first slot (its
        state restarts at 0)."""
        s, out = state, []
        for t in range(obs.shape[0]):
            s = self.advance(self.policy_input(obs[t]), s * keep[t].unsqueeze(-1))
            out.append(self.features(s))
        return torch.stack(out)


class LSTMGaussianPolicy(GRUGaussianPolicy):
    """π(a | o_1..t) through an LSTM: (h_t, c_t) = LSTM(o_t, (h_{t−1}, c_{t−1})), both 0 at an
    episode start; the state is [h, c] (2·recurrent_size values) and the trunk reads h_t. The
    LSTM keeps PyTorch's initialisation."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: TRPOConfig, input_dim: int | None = None):
        super().__init__(obs_dim, act_dim, cfg, input_dim)
        self.state_size = 2 * cfg.recurrent_size
        self.cell = nn.LSTMCell(self.input_dim, cfg.recurrent_size)

    def advance(self, x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        h, c = self.cell(x, (state[..., : self.recurrent_size], state[..., self.recurrent_size :]))
        return torch.cat([h, c], dim=-1)

    def features(self, state: torch.Tensor) -> torch.Tensor:
        return state[..., : self.recurrent_size]


class HistogramGaussianPolicy(GRUGaussianPolicy):
    """π(a | o_1..t) through a learned histogram filter (`uavbs.learn.histogram`): its state is the
    evidence over a grid of the cluster's offset and the latest input, and the trunk reads the
    posterior's summary beside the input. The likelihood MLP has the trunk's widths."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: TRPOConfig, input_dim: int | None = None):
        cell = HistogramCell(
            input_dim or obs_dim,
            cfg.histogram_cells,
            cfg.histogram_basis,
            cfg.hidden_sizes,
            cfg.histogram_mode,
        )
        GaussianPolicy.__init__(self, obs_dim, act_dim, cfg, input_dim, cell.feature_size)
        self.cell = cell
        self.state_size, self.recurrent_size = cell.state_size, cell.feature_size
        self.label_columns = LABEL_COLUMNS  # its own estimate of the auxiliary labels

    def features(self, state: torch.Tensor) -> torch.Tensor:
        return self.cell.summary(state)

    def step(
        self, obs: torch.Tensor, state: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        s, features = self.cell.step(self.policy_input(obs), state)
        return *self.heads(features), s

    def replay(self, obs: torch.Tensor, state: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        return self.cell.replay(self.policy_input(obs), state, keep)

    def replay_posterior(
        self, obs: torch.Tensor, state: torch.Tensor, keep: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(the summaries [L, C', F], the log-posterior over the cells [L, C', cells²]) of `replay`."""
        x = self.policy_input(obs)
        evidence, r = self.cell.replay_evidence(x, state, keep)
        return self.cell.posterior_summary(evidence, x, r), self.cell.log_posterior(evidence)

    def posterior_target(self, obs: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
        """[N, cells²]: the cells of the cluster's offset from the start, c − p₀ = (c − p) + (p − p₀),
        from the cluster's offset from the UAV [N, 2] and the odometry of observations [N, obs]."""
        odometry = self.policy_input(obs)[..., -ODOMETRY : -ODOMETRY + 2]
        return self.cell.cell_weights(offset + odometry)


def make_policy(
    obs_dim: int, act_dim: int, cfg: TRPOConfig, input_dim: int | None = None
) -> GaussianPolicy:
    """The policy `cfg.policy` names."""
    classes = {
        "mlp": GaussianPolicy,
        "gru": GRUGaussianPolicy,
        "lstm": LSTMGaussianPolicy,
        "histogram": HistogramGaussianPolicy,
    }
    return classes[cfg.policy](obs_dim, act_dim, cfg, input_dim)


class ValueNet(nn.Module):
    """V(s) = μ_R + σ_R·f(s): the trunk shape and a scalar head on normalised returns.

    Returns of this task are 10²–10³; regressed directly with Adam (lr 1e-3) they saturate
    the tanh units and V collapses to a constant. So the head predicts standardised returns, and when the
    running (μ_R, σ_R) move, the head is rescaled so that V itself is unchanged (PopArt,
    van Hasselt et al. 2016). With `preserve=False` the head is left alone and V moves with
    (μ_R, σ_R) (ART without POP): when the return mean jumps by many σ, PopArt's kept values sit
    that far from the new targets, and Adam closes the gap by saturating the trunk faster than
    it moves the one bias. With `normalize=False`, μ_R = 0 and σ_R = 1 stay fixed.
    """

    def __init__(self, obs_dim: int, cfg: TRPOConfig):
        super().__init__()
        self.trunk = mlp([obs_dim, *cfg.hidden_sizes], cfg.activation)
        self.head = nn.Linear(cfg.hidden_sizes[-1], 1)
        if cfg.init == "orthogonal":
            orthogonal_init(self.trunk, self.head, 1.0)
        self.normalize, self.rate = cfg.value_normalization, cfg.value_norm_rate
        self.preserve = cfg.value_norm_preserve
        self.register_buffer("ret_mean", torch.zeros(()))
        self.register_buffer("ret_sq", torch.ones(()))  # running E[R²]
        self.register_buffer("ready", torch.zeros((), dtype=torch.bool))

    @property
    def ret_std(self) -> torch.Tensor:
        return (self.ret_sq - self.ret_mean**2).clamp_min(1e-8).sqrt()

    def normalized(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(obs)).squeeze(-1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.ret_mean + self.ret_std * self.normalized(obs)

    @torch.no_grad()
    def update_stats(self, targets: torch.Tensor) -> None:
        """Move (μ_R, E[R²]) towards the batch's, by `rate` (the first batch sets them), and
        rescale the head: w ← w·σ/σ', b ← (σ·b + μ − μ')/σ' keeps V(s) exactly (`preserve`)."""
        if not self.normalize:
            return
        m, sq = targets.mean(), (targets**2).mean()
        r = 1.0 if not bool(self.ready) else self.rate
        old_mean, old_std = self.ret_mean.clone(), self.ret_std.clone()
        self.ret_mean.mul_(1 - r).add_(r * m)
        self.ret_sq.mul_(1 - r).add_(r * sq)
        self.ready.fill_(True)
        if not self.preserve:
            return
        new_std = self.ret_std
        self.head.weight.mul_(old_std / new_std)
        self.head.bias.mul_(old_std).add_(old_mean - self.ret_mean).div_(new_std)


def gaussian_log_prob(
    mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor
) -> torch.Tensor:
    """log N(a; μ, σ²) summed over action dimensions."""
    z = (actions - mean) * torch.exp(-log_std)
    return (
        -0.5 * z * z - log_std - 0.5 * torch.log(torch.tensor(2 * torch.pi, dtype=mean.dtype))
    ).sum(-1)


def surrogate_output_gradient(
    mean: torch.Tensor,
    log_std: torch.Tensor,
    actions: torch.Tensor,
    old_log_probs: torch.Tensor,
    advantages: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """L = (1/n)·Σ_s r_s·A_s, r_s = π(a_s|s)/π_old(a_s|s), and its gradient in the outputs:
    ∂L/∂μ = (1/n)·r·A·z/σ and ∂L/∂log σ = (1/n)·r·A·(z² − 1), with z = (a − μ)/σ."""
    inv_std = torch.exp(-log_std)
    z = (actions - mean) * inv_std
    ratio = torch.exp(gaussian_log_prob(mean, log_std, actions) - old_log_probs)
    w = (ratio * advantages / mean.shape[0]).unsqueeze(-1)
    return (ratio * advantages).mean(), w * z * inv_std, w * (z * z - 1.0)


def gaussian_kl(
    mu0: torch.Tensor, ls0: torch.Tensor, mu1: torch.Tensor, ls1: torch.Tensor
) -> torch.Tensor:
    """KL(N0 ‖ N1) per state = Σ_i [ls1 − ls0 + (σ0² + (μ0 − μ1)²) / (2σ1²) − 1/2]."""
    return (
        ls1 - ls0 + (torch.exp(2 * ls0) + (mu0 - mu1) ** 2) / (2 * torch.exp(2 * ls1)) - 0.5
    ).sum(-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """H = Σ_i (ls_i + ½·log(2πe)) per state."""
    return (log_std + 0.5 * (1.0 + torch.log(torch.tensor(2 * torch.pi, dtype=log_std.dtype)))).sum(
        -1
    )
