"""`uavbs probe`: what a recurrent policy's memory holds of where the users are.

A trained GRU or LSTM policy flies `episodes` mean-action episodes of its own env (the cluster
where its config puts it). Every slot records the features h_t its trunk reads beside the label
y_t = ((c − p_t)/L, ‖c − p_t‖/L): the cluster centre's offset from the UAV at the slot the policy
read, and its range, as the auxiliary task (`trpo.aux_epochs`) defines them. A linear probe
y ≈ W·h + b is fitted by least squares on the first half of the episodes and scored on the
other half, beside two references on the same states: the mean label (knowing nothing) and the
range known exactly with the bearing unknown (the best prediction of the offset from the range
alone). A memory below the second knows the bearing, which one slot's RSS cannot tell.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import torch

from uavbs.config import ConfigError
from uavbs.system.results import atomic_path
from uavbs.system.sampler import run_episodes
from uavbs.system.schema import EVAL_EPISODE, STEP
from uavbs.tools.evaluate import find_checkpoints, load_trained, result_labels

RANGE_BINS = 20  # quantile bins of the range for the range-only reference


def fit_probe(h: np.ndarray, y: np.ndarray, ridge: float = 1e-6) -> np.ndarray:
    """W [H + 1, D] minimising ‖[h, 1]·W − y‖² + ridge·N·‖W‖² (the ridge keeps a saturated
    state's collinear features solvable): W = (XᵀX + ridge·N·I)⁻¹ Xᵀy with X = [h, 1]."""
    x = np.c_[h, np.ones(len(h))]
    gram = x.T @ x + ridge * len(h) * np.eye(x.shape[1])
    return np.linalg.solve(gram, x.T @ y)


def probe_mse(w: np.ndarray, h: np.ndarray, y: np.ndarray) -> float:
    """(1/N)·Σ_n ‖[h_n, 1]·W − y_n‖²."""
    err = np.c_[h, np.ones(len(h))] @ w - y
    return float((err * err).sum(1).mean())


def mean_label_mse(y_fit: np.ndarray, y_test: np.ndarray) -> float:
    """(1/N)·Σ_n ‖y_n − ȳ_fit‖² over the test labels: the error of knowing nothing."""
    return float(((y_test - y_fit.mean(0)) ** 2).sum(1).mean())


def range_only_mse(y_fit: np.ndarray, y_test: np.ndarray, bins: int = RANGE_BINS) -> float:
    """The error of knowing the range r = y[:, 2] exactly and not the bearing: each test offset
    is predicted by the mean fitted offset of its range's bin (quantile bins of the fit's r),
    E[(c − p)/L | r], and the range itself has no error."""
    edges = np.quantile(y_fit[:, 2], np.linspace(0.0, 1.0, bins + 1))[1:-1]
    fit_bin, test_bin = np.searchsorted(edges, y_fit[:, 2]), np.searchsorted(edges, y_test[:, 2])
    means = np.stack([y_fit[fit_bin == b, :2].mean(0) for b in range(bins)])
    return float(((y_test[:, :2] - means[test_bin]) ** 2).sum(1).mean())


def rollout_features(
    path: Path, episodes: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(features [N, H], labels [N, 3], episode of each row) of the policy at `path` over
    `episodes` mean-action episodes from `seed`, one row per slot it acted in."""
    cfg, env, policy = load_trained(path, episodes)
    if not hasattr(policy, "features"):
        raise ConfigError(
            f"{path}: trpo.policy: {cfg.trpo.policy} has no memory to probe (gru or lstm has)"
        )
    state = policy.initial_state(episodes)
    feats, labels = [], []  # per slot, of every env: run_episodes' rows pick the live ones

    def act(obs: np.ndarray) -> np.ndarray:
        nonlocal state
        with torch.no_grad():
            mean, _, state = policy.step(torch.from_numpy(obs), state)
        offset = (env.state.center - env.state.uav[:, :2]) / cfg.env.area_half_width
        feats.append(policy.features(state).numpy())
        labels.append(np.c_[offset, np.hypot(offset[:, 0], offset[:, 1])])
        return mean.numpy()

    rows = run_episodes(env, seed, act)
    step, episode = (rows.column(c).to_numpy() for c in (STEP, EVAL_EPISODE))
    return np.stack(feats)[step, episode], np.stack(labels)[step, episode], episode


def probe(path: Path, episodes: int, seed: int) -> dict[str, float]:
    """The probe's and the references' label MSE on the second half of the episodes."""
    h, y, episode = rollout_features(path, episodes, seed)
    fit, test = episode < episodes // 2, episode >= episodes // 2
    w = fit_probe(h[fit], y[fit])
    known = {
        "probe": probe_mse(w, h[test], y[test]),
        "mean_label": mean_label_mse(y[fit], y[test]),
        "range_only": range_only_mse(y[fit], y[test]),
    }
    return {
        "episodes": float(episodes),
        **{f"mse_{k}": v for k, v in known.items()},
        "r2": 1.0 - known["probe"] / known["mean_label"],
        "probe_fit": probe_mse(w, h[fit], y[fit]),
    }


def probe_all(
    results: list[str], trial: list[str] | None, episodes: int, seed: int, out: str | None
) -> pd.DataFrame:
    """`probe` of every trial of `results` (experiment folders or checkpoint files), one row
    each; written to `out` (CSV) when given."""
    rows = []
    for res, name in zip(results, result_labels(results), strict=True):
        for tid, file in find_checkpoints(res, trial, None).items():
            rows.append({"experiment": name, "trial_id": tid, **probe(file, episodes, seed)})
    table = pd.DataFrame(rows)
    if out:
        with atomic_path(out) as tmp:
            table.to_csv(tmp, index=False)
    return table
