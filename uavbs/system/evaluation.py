"""Episodes of the reference policies under the agent's evaluation draws, and their summaries.

A reference run from the evaluation seed meets the same users, shadowing and fading as the
agent's evaluation episodes (the env's draws do not depend on the actions), so the numbers of
`summarise` compare policies on common random numbers.
"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pyarrow as pa

from uavbs.config import EnvConfig
from uavbs.sim.env import UAVBSVectorEnv
from uavbs.sim.policies import REFERENCES
from uavbs.system.sampler import run_episodes

NEAR_M = 300.0  # "on the cluster": within this horizontal distance of its centre
START_BANDS_M = (1000.0, 2000.0, 3000.0)  # bands of the start's distance: ≤ 1 km, 1–2, 2–3, > 3
# the per-slot quantities summarised by their mean over all steps
MEANS = (
    "reward",
    "speed_violation",
    "boundary_violation",
    "log_sum_snr",
    "delta_r",
    "sum_rate",
    "h",
    "speed",
    "distance",
)


def evaluate_reference(name: str, env_cfg: EnvConfig, episodes: int, seed: int) -> pa.RecordBatch:
    """`episodes` episodes of the reference policy `name` (`uavbs.sim.policies.REFERENCES`)."""
    if name not in REFERENCES:
        raise ValueError(f"reference policy: unknown {name!r}; valid: {', '.join(REFERENCES)}")
    # a reference flies absolute actions, never a residual on another policy's
    env = UAVBSVectorEnv(episodes, config=env_cfg.model_copy(update={"action_offset": "none"}))
    policy = REFERENCES[name]()
    policy.reset(episodes)
    return run_episodes(env, seed, lambda obs: policy.act(obs, env))


def summarise(trajectories: pd.DataFrame) -> dict[str, float]:
    """One policy's episodes (rows of `run_episodes`) in a few numbers: reward per slot, Δr,
    sum-rate, the final distance, the share of episodes that end within `NEAR_M` of the cluster
    centre and the first slot within it (mean over the episodes that get there)."""
    eps = trajectories.sort_values(["episode", "step"]).groupby("episode")
    final = eps.distance.last()
    near = trajectories[trajectories.distance <= NEAR_M].groupby("episode").step.min()
    return {
        "episodes": float(eps.ngroups),
        **{name: float(trajectories[name].mean()) for name in MEANS},
        "final_distance": float(final.mean()),
        "near_at_end": float((final <= NEAR_M).mean()),
        "first_near_slot": float(near.mean()) if len(near) else float("nan"),
        **by_start_distance(trajectories),
    }


def start_band_columns() -> list[str]:
    """The names of `by_start_distance`'s numbers, nearest band first."""
    edges = [0, *(int(e) for e in START_BANDS_M)]
    return [f"delta_r_start_{a}_{b}m" for a, b in itertools.pairwise(edges)] + [
        f"delta_r_start_{edges[-1]}m_up"
    ]


def by_start_distance(
    trajectories: pd.DataFrame, episode: tuple[str, ...] = ("episode",)
) -> dict[str, float]:
    """Δr (the mean over all slots) of the episodes whose first slot lies in each band of
    distance to the cluster centre (`START_BANDS_M`: ≤ 1 km, 1–2, 2–3, > 3 km); NaN for a band
    without an episode. `episode`: the columns that tell an episode (with `placement` when
    several placements are pooled)."""
    eps = trajectories.sort_values([*episode, "step"]).groupby(list(episode))
    band = np.searchsorted(START_BANDS_M, eps.distance.first().to_numpy(), side="left")
    delta_r = eps.delta_r.mean().to_numpy()
    return {
        name: float(delta_r[band == i].mean()) if (band == i).any() else float("nan")
        for i, name in enumerate(start_band_columns())
    }


def reference_table(env_cfg: EnvConfig, episodes: int, seed: int) -> pd.DataFrame:
    """`summarise` of every reference policy, one row each (column `policy`)."""
    rows = []
    for name in REFERENCES:
        batch = evaluate_reference(name, env_cfg, episodes, seed)
        rows.append({"policy": name, **summarise(batch.to_pandas())})
    return pd.DataFrame(rows)


def share_of_the_way(agent: float, hover: float, fly_to: float) -> float:
    """Where the agent stands from hovering in place (0) to flying to the cluster (1)."""
    return (agent - hover) / (fly_to - hover) if fly_to != hover else float("nan")
