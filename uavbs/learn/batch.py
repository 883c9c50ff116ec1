"""The learner's view of one iteration's samples: typed tensors, flat over rows."""

from __future__ import annotations

from typing import NamedTuple

import torch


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
    # [N, H] a recurrent policy's state entering each row (0 at an episode start); None without
    policy_state: torch.Tensor | None = None
