"""The report's figures: the paper's Figs. 1 and 2, TRPO diagnostics and the trajectories.

Curves are grouped by (experiment, radio, reward function): the mean over seeds per iteration with
a ±1 std band; every legend says how many trials and iterations it holds. The reference policies
are drawn as lines (`uavbs.tools.references`).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd

from uavbs.system.results import atomic_path
from uavbs.tools import references
from uavbs.tools.references import GROUP

FIG1 = (
    ("reward", "average reward", ""),
    ("speed_violation", "speed violation", ""),
    ("boundary_violation", "boundary violation", ""),
    ("log_sum_snr", "log10 Σ rss/σ²", ""),
)
FIG2 = (
    ("speed", "speed", "m/s"),
    ("h", "height", "m"),
    ("distance", "distance to cluster centre", "m"),
    ("delta_r", "Δr = rate / heuristic rate", ""),
)
DIAG = (
    ("trpo_kl", "mean KL of the accepted step", ""),
    ("trpo_accepted", "line search accepted", "fraction"),
    ("trpo_entropy", "policy entropy", "nats"),
    ("trpo_explained_variance", "explained variance of V", ""),
)


def _label(key: tuple, frame: pd.DataFrame) -> str:
    n = frame.trial_id.nunique()
    its = frame.groupby("trial_id").iteration.max()
    span = f"{its.min()}" if its.min() == its.max() else f"{its.min()}–{its.max()}"
    return f"{key[1]} {key[2]} ({n} trials, {span} it.)"


def _curves(ax: plt.Axes, m: pd.DataFrame, metric: str, smooth: int, colors: dict) -> None:
    for key, g in m.groupby(list(GROUP)):
        per_trial = g.pivot_table(index="iteration", columns="trial_id", values=metric).astype(
            float
        )
        if smooth > 1:
            per_trial = per_trial.rolling(smooth, min_periods=1).mean()
        mean, std = per_trial.mean(axis=1), per_trial.std(axis=1).fillna(0.0)
        c = colors[key]
        ax.plot(mean.index, mean.values, color=c, lw=1.4, label=_label(key, g))
        ax.fill_between(
            mean.index, (mean - std).values, (mean + std).values, color=c, alpha=0.2, lw=0
        )


def _figure(
    m: pd.DataFrame,
    panels: tuple,
    title: str,
    path: Path,
    smooth: int,
    colors: dict,
    refs: dict | None = None,
) -> None:
    """Four panels of per-iteration curves; `refs` adds each group's reference policies as lines."""
    fig, axes = plt.subplots(1, 4, figsize=(17, 3.6))
    for ax, (metric, name, unit), letter in zip(axes, panels, "abcd", strict=True):
        if metric in m:
            _curves(ax, m, metric, smooth, colors)
        if refs:
            references.draw_lines(ax, refs, metric, colors)
        ax.set_title(f"({letter}) {name}", fontsize=10)
        ax.set_xlabel("iteration")
        ax.set_ylabel(f"{name} ({unit})" if unit else name, fontsize=9)
        ax.grid(alpha=0.3)
    if axes[0].get_legend_handles_labels()[0]:  # no curve: no legend
        axes[0].legend(fontsize=7, loc="best")
    if refs:
        references.style_legend(axes[-1])
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def cluster_centers_of(episodes: pd.DataFrame, fallback: tuple[float, float] | None) -> list:
    """The distinct cluster centres of these episodes' steps (`cluster_x`, `cluster_y`: each
    episode may have its own), or `fallback` where the trajectories do not record them."""
    if {"cluster_x", "cluster_y"} <= set(episodes.columns) and episodes.cluster_x.notna().any():
        xy = episodes[["cluster_x", "cluster_y"]].dropna().drop_duplicates()
        return [tuple(v) for v in xy.to_numpy()]
    return [fallback] if fallback is not None else []


def _trajectory_figure(
    t: pd.DataFrame,
    path: Path,
    colors: dict,
    ref_paths: dict | None = None,
    area: float = 2000.0,
    center: tuple[float, float] = (1500.0, 1500.0),
    radius: float = 100.0,
) -> None:
    groups = list(t.groupby(list(GROUP)))
    fig, axes = plt.subplots(
        2, len(groups), figsize=(max(4.2 * len(groups), 6.5), 7.6), squeeze=False
    )
    for col, (key, g) in enumerate(groups):
        last = g[g.iteration == g.iteration.max()]
        top, side = axes[0, col], axes[1, col]
        top.add_patch(
            plt.Rectangle((-area, -area), 2 * area, 2 * area, fill=False, ls="--", color="grey")
        )
        for c in cluster_centers_of(last, center):
            top.add_patch(plt.Circle(c, radius, color="tab:green", alpha=0.35))
        for (_, _), ep in last.groupby(["trial_id", "episode"]):
            ep = ep.sort_values("step")
            top.plot(ep.x, ep.y, color=colors[key], lw=0.8, alpha=0.7)
            top.plot(ep.x.iloc[0], ep.y.iloc[0], "o", color=colors[key], ms=3)
            side.plot(ep.step, ep.h, color=colors[key], lw=0.8, alpha=0.7)
        for name, frame in (ref_paths or {}).get(key, {}).items():  # from the same starts
            style = references.STYLES[name]
            for _, ep in frame[frame.episode.isin(last.episode.unique())].groupby("episode"):
                ep = ep.sort_values("step")
                top.plot(ep.x, ep.y, color="dimgrey", ls=style, lw=0.8)
                side.plot(ep.step, ep.h, color="dimgrey", ls=style, lw=0.8)
        top.set_xlim(-area * 1.05, area * 1.05)
        top.set_ylim(-area * 1.05, area * 1.05)
        top.set_aspect("equal")
        top.set_title(f"{key[1]} {key[2]}: iteration {int(last.iteration.max())}", fontsize=9)
        top.set_xlabel("x (m)")
        top.set_ylabel("y (m)")
        side.set_xlabel("slot")
        side.set_ylabel("height (m)")
        side.set_ylim(30, 160)
        side.grid(alpha=0.3)
    fig.suptitle(
        "evaluation episodes (mean action): top-down path (cluster in green) and height\ngrey: "
        "fly to the cluster (dashed), the RSS rule (dash-dot) and the RSS Bayes filter "
        "(dash-dot-dot) from the same starts",
        fontsize=10,
    )
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def experiment_figures(
    m: pd.DataFrame,
    t: pd.DataFrame,
    exp: str,
    outdir: Path,
    smooth: int,
    colors: dict,
    ref_tables: dict,
    envs: dict,
) -> None:
    """Figs. 1 and 2 (with the reference policies), the TRPO diagnostics and the trajectories."""
    me = m[m.experiment == exp]
    refs = {k: v for k, v in ref_tables.items() if k[0] == exp}
    for panels, name, what in (
        (FIG1, "fig1", "Fig. 1 — reward, violations, RSS"),
        (FIG2, "fig2", "Fig. 2 — speed, height, distance, Δr"),
    ):
        title = f"{exp}: {what} (mean ± 1 std over seeds; lines: reference policies)"
        _figure(me, panels, title, outdir / f"{exp}-{name}.png", smooth, colors, refs)
    _figure(me, DIAG, f"{exp}: TRPO diagnostics", outdir / f"{exp}-trpo.png", smooth, colors)
    te = t[t.experiment == exp] if not t.empty else t
    if not te.empty:
        n = int(te.episode.max()) + 1
        paths = {key: references.trajectories(envs[key][0], n, envs[key][1]) for key in refs}
        _trajectory_figure(te, outdir / f"{exp}-trajectories.png", colors, paths)


def summary_bars(summary: pd.DataFrame, path: Path, metric: str = "delta_r") -> None:
    """A bar per policy and radio of an `uavbs evaluate` summary: trained trials grouped by their
    experiment (`trained (EXPERIMENT/trial)`: the mean over its trials, the bar's whisker their
    min–max), the references as they are."""
    s = summary.copy()
    s["group"] = s.policy.str.extract(r"^trained \(([^/)]+)/")[0].fillna(
        s.policy.str.replace(r" \([a-z-]+, r\d\)$", "", regex=True)
    )
    radios = list(dict.fromkeys(s.radio))
    fig, axes = plt.subplots(1, len(radios), figsize=(6.2 * len(radios), 4.6), squeeze=False)
    for ax, radio in zip(axes[0], radios, strict=True):
        g = s[s.radio == radio].groupby("group", sort=False)[metric].agg(["mean", "min", "max"])
        g = g.sort_values("mean")
        trained = [name in set(s.group[s.policy.str.startswith("trained")]) for name in g.index]
        ax.barh(
            g.index,
            g["mean"],
            xerr=[g["mean"] - g["min"], g["max"] - g["mean"]],
            color=["tab:blue" if t else "lightgrey" for t in trained],
            capsize=2,
        )
        ax.set_title(f"{radio}: {metric} (blue: trained, mean and min–max over seeds)", fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def learning_curves(
    m: pd.DataFrame,
    path: Path,
    references: pd.DataFrame | None = None,
    metric: str = "delta_r",
    smooth: int = 10,
) -> None:
    """A panel per radio: each experiment's `metric` over env-steps (a rolling mean over `smooth`
    iterations; the mean over its trials, the band their min–max), and the references of an
    `uavbs evaluate` summary (its rows that are not `trained …`) as labelled grey lines."""
    radios = list(dict.fromkeys(m.radio))
    # an experiment's colour is the same in every panel
    # tab20 beyond 10 experiments: the default cycle repeats its colours after C9
    names = list(dict.fromkeys(m.experiment))
    cmap = plt.get_cmap("tab20") if len(names) > 10 else None
    colour = {n: cmap(i % 20) if cmap else f"C{i}" for i, n in enumerate(names)}
    fig, axes = plt.subplots(1, len(radios), figsize=(6.2 * len(radios), 4.2), squeeze=False)
    for ax, radio in zip(axes[0], radios, strict=True):
        for name, g in m[m.radio == radio].groupby("experiment", sort=False):
            per_trial = g.pivot_table(index="env_steps", columns="trial_id", values=metric)
            per_trial = per_trial.astype(float).rolling(smooth, min_periods=1).mean()
            x = per_trial.index / 1e6
            ax.plot(
                x,
                per_trial.mean(axis=1),
                lw=1.4,
                color=colour[name],
                label=f"{name} ({per_trial.shape[1]} seed{'s' * (per_trial.shape[1] > 1)})",
            )
            lo, hi = per_trial.min(axis=1), per_trial.max(axis=1)
            ax.fill_between(x, lo, hi, color=colour[name], alpha=0.2, lw=0)
        if references is not None:
            mine = references[references.radio == radio]
            refs = mine[~mine.policy.str.startswith("trained")]
            drawn = set()
            for policy, value in refs[["policy", metric]].values:
                short = policy.split(" (")[0]
                if short in drawn:  # one line per kind (the two filter profiles agree)
                    continue
                drawn.add(short)
                ax.axhline(value, color="grey", ls=":", lw=0.9)
                ax.annotate(
                    short,
                    (1.0, value),
                    xycoords=("axes fraction", "data"),
                    xytext=(-2, 2),
                    textcoords="offset points",
                    ha="right",
                    fontsize=7,
                    color="grey",
                )
        ax.set_title(f"{radio}: {metric} while training", fontsize=10)
        ax.set_xlabel("env-steps (M)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, 0.93))
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
