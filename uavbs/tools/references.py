"""The reference policies beside the agents in `uavbs report`: hover in place, fly to the cluster,
the RSS-only rule and the RSS Bayes filter, each run in the env of an experiment's group from its
evaluation seed."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd

from uavbs.config import EnvConfig, TrialConfig
from uavbs.system.evaluation import evaluate_reference, reference_table, share_of_the_way

GROUP = ("experiment", "radio", "reward_fn")  # the columns that make a curve
Key = tuple[str, str, str]  # a group: (experiment, radio, reward function)
HOVER, FLY_TO = "hover", "fly-to-cluster"
STYLES = {
    HOVER: ":",
    FLY_TO: "--",
    "run-and-tumble (RSS only)": "-.",
    "Bayes filter (RSS only, model-based)": (0, (5, 1, 1, 1, 1, 1)),
}


def group_envs(experiments: list[Path], keys: list[Key]) -> dict[Key, tuple[EnvConfig, int]]:
    """The env config and evaluation seed of each group, from its experiment's trials.parquet
    (the first trial of the group); spec defaults with the group's radio and reward otherwise."""
    found: dict[Key, tuple[EnvConfig, int]] = {}
    for exp in experiments:
        path = exp / "trials.parquet"
        if not path.is_file():
            continue
        for cfg_json in pd.read_parquet(path, columns=["config"]).config:
            cfg = TrialConfig.model_validate(json.loads(cfg_json))
            found.setdefault(
                (exp.name, cfg.env.radio, cfg.env.reward), (cfg.env, cfg.evaluation.seed)
            )
    for key in keys:
        found.setdefault(key, (EnvConfig(radio=key[1], reward=key[2]), 10_000))
    return {k: found[k] for k in keys}


def reference_tables(
    envs: dict[Key, tuple[EnvConfig, int]], episodes: int
) -> dict[Key, pd.DataFrame]:
    """`reference_table` per group (indexed by policy), computed once per distinct env and seed."""
    cache: dict[str, pd.DataFrame] = {}
    out = {}
    for key, (env, seed) in envs.items():
        ident = f"{env.model_dump_json()}|{seed}"
        if ident not in cache:
            cache[ident] = reference_table(env, episodes, seed).set_index("policy")
        out[key] = cache[ident]
    return out


def draw_lines(ax: plt.Axes, refs: dict[Key, pd.DataFrame], metric: str, colors: dict) -> None:
    """Each group's references as horizontal lines in its colour (styles in `STYLES`)."""
    for key, table in refs.items():
        if metric in table.columns:
            for policy, style in STYLES.items():
                ax.axhline(
                    table.loc[policy, metric], color=colors[key], ls=style, lw=0.9, alpha=0.8
                )


def style_legend(ax: plt.Axes) -> None:
    handles = [plt.Line2D([], [], color="grey", ls=ls, lw=0.9) for ls in STYLES.values()]
    ax.legend(handles, list(STYLES), fontsize=7, loc="best", title="references", title_fontsize=7)


def trajectories(env: EnvConfig, episodes: int, seed: int) -> dict[str, pd.DataFrame]:
    """The fly-to, RSS-rule and Bayes-filter episodes from the agent's evaluation seed (the same
    starts)."""
    return {
        name: evaluate_reference(name, env, episodes, seed).to_pandas()
        for name in STYLES
        if name != HOVER
    }


def placement(refs: dict[Key, pd.DataFrame], key: Key, metric: str, value: float) -> str:
    """' (hover h, fly-to f: the agent at x of the way)', for a claim about `metric`."""
    table = refs.get(key)
    if table is None or metric not in table.columns or not math.isfinite(value):
        return ""
    hover, fly = float(table.loc[HOVER, metric]), float(table.loc[FLY_TO, metric])
    share = share_of_the_way(value, hover, fly)
    return f" (hover {hover:.3g}, fly-to {fly:.3g}: the agent at {share:.2f} of the way)"


def table_lines(refs: dict[Key, pd.DataFrame], episodes: int) -> list[str]:
    """The summary's table of the references, one row per group and policy."""
    lines = [
        f"## Reference policies ({episodes} episodes from each group's evaluation seed)",
        "",
        "| experiment | radio | reward | policy | reward / slot | Δr | sum-rate | distance (m) | "
        "final distance (m) | within 300 m at the end |",
        "|---|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for (exp, radio, reward), table in refs.items():
        for policy, r in table.iterrows():
            lines.append(
                f"| {exp} | {radio} | {reward} | {policy} | {r.reward:.2f} | {r.delta_r:.3f} | "
                f"{r.sum_rate:.2f} | {r.distance:.0f} | {r.final_distance:.0f} | {r.near_at_end:.0%} |"
            )
    return lines
