"""`uavbs report`: the paper's figures, a summary table and a claim-by-claim check, from parquet.

Input: experiment folders (holding `metrics/`) or storage folders that contain several.
Curves are grouped by (experiment, radio, reward function): the mean over seeds per
iteration with a ±1 std band. Partial results of a running experiment are fine; every
legend says how many trials and iterations it holds.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from uavbs.system.export import trial_key
from uavbs.system.results import ResultsError, atomic_path, read_trials
from uavbs.tools import references
from uavbs.tools.claims import claims
from uavbs.tools.figures import experiment_figures
from uavbs.tools.references import GROUP

SUMMARY_METRICS = (
    "reward",
    "speed_violation",
    "angle_violation",
    "boundary_violation",
    "log_sum_snr",
    "speed",
    "h",
    "distance",
    "delta_r",
    "sum_rate",
    "heuristic_sum_rate",
)
TABLE_METRICS = tuple(
    m for m in SUMMARY_METRICS if m not in ("angle_violation", "heuristic_sum_rate")
)


def find_experiments(paths: list[str]) -> list[Path]:
    found: list[Path] = []
    for p in map(Path, paths):
        if (p / "metrics").is_dir():
            found.append(p)
        elif p.is_dir():
            found += sorted(d for d in p.iterdir() if (d / "metrics").is_dir())
        else:
            raise FileNotFoundError(f"{p}: no such folder")
    if not found:
        raise FileNotFoundError(f"{', '.join(paths)}: no experiment (a folder with metrics/) found")
    return found


def finished_trials(exp: Path) -> set[str]:
    """The trials that ran all their iterations (TERMINATED in the experiment's trials.parquet)."""
    return {
        r["trial_id"]
        for r in read_trials(str(exp.parent), exp.name)
        if r.get("status") == "TERMINATED"
    }


def load(paths: list[str], finished_only: bool = False) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Every experiment's metrics and trajectories; `finished_only` keeps the trials that ran all
    their iterations (a running or interrupted grid's others would mix budgets in the means).

    A trial found in two sources (a storage folder and a `uavbs fetch` or `uavbs export` copy of
    it, the same folder twice, or two runs of parts of a grid) counts once: from the source holding
    most of its iterations."""
    sources = []
    for exp in find_experiments(paths):
        keep = finished_trials(exp) if finished_only else None
        m = pd.read_parquet(exp / "metrics")
        t = pd.read_parquet(exp / "trajectories") if (exp / "trajectories").is_dir() else None
        if keep is not None:
            m = m[m.trial_id.isin(keep)]
            t = None if t is None else t[t.trial_id.isin(keep)]
        sources.append((exp.name, m, t))
    # a trial is its grid values (`trial_key`): the same trial under another grid index (a run of
    # a part of the grid) counts once too
    best: dict[tuple[str, str], tuple[int, int, str]] = {}  # → (iterations, source, trial id)
    for i, (name, m, _) in enumerate(sources):
        for tid, last in m.groupby("trial_id").iteration.max().items():
            key = (name, trial_key(tid))
            if key not in best or last > best[key][0]:
                best[key] = (int(last), i, tid)
    metrics, traj = [], []
    for i, (name, m, t) in enumerate(sources):
        mine = {tid for (n, _), (_, j, tid) in best.items() if n == name and j == i}
        metrics.append(m[m.trial_id.isin(mine)].assign(experiment=name))
        if t is not None:
            traj.append(t[t.trial_id.isin(mine)].assign(experiment=name))
    if finished_only and not any(len(m) for m in metrics):
        raise ResultsError(f"{', '.join(paths)}: no trial has finished all its iterations yet")
    return pd.concat(metrics, ignore_index=True), (
        pd.concat(traj, ignore_index=True) if traj else pd.DataFrame()
    )


def last_fraction_stats(m: pd.DataFrame, fraction: float = 0.1) -> pd.DataFrame:
    """Per group and metric: mean ± std over trials of each trial's mean over its last
    `fraction` of iterations."""
    rows = []
    for key, g in m.groupby(list(GROUP)):
        per_trial = []
        for _, tr in g.groupby("trial_id"):
            k = max(1, math.ceil(fraction * tr.iteration.max()))
            per_trial.append(
                tr[tr.iteration > tr.iteration.max() - k][list(SUMMARY_METRICS)].mean()
            )
        pt = pd.DataFrame(per_trial)
        row = dict(zip(GROUP, key, strict=True))
        row.update({"trials": len(pt), "iterations": int(g.iteration.max())})
        for metric in SUMMARY_METRICS:
            row[f"{metric}_mean"], row[f"{metric}_std"] = (
                pt[metric].mean(),
                pt[metric].std(ddof=1) if len(pt) > 1 else 0.0,
            )
        rows.append(row)
    return pd.DataFrame(rows)


def oracle_table(radios: list[str], draws: int = 3) -> pd.DataFrame:
    from uavbs.config import EnvConfig
    from uavbs.sim.reference import oracle_draws

    rows = []
    for radio in radios:
        res = oracle_draws(EnvConfig(radio=radio), draws, samples=192)
        rows.append(
            {
                "radio": radio,
                "heuristic_expected_sum_rate": np.mean([r.heuristic_sum_rate for r in res]),
                "oracle_expected_sum_rate": np.mean([r.sum_rate for r in res]),
            }
        )
    return pd.DataFrame(rows)


def returns_report(m: pd.DataFrame, paths: list[str], outdir: Path, smooth: int) -> Path:
    """For an env other than uavbs (no Δr, no UAV references or claims): the episode return over
    iterations per experiment (mean ± std over its trials) and its final value."""
    fig, ax = plt.subplots(figsize=(7, 4))
    lines = [
        "# uavbs report",
        "",
        f"Sources: {', '.join(str(p) for p in find_experiments(paths))}",
        "",
        "The episode return, per experiment: mean ± std over trials of each trial's mean over its "
        "last 10% of iterations.",
        "",
        "| experiment | trials | iterations | episode return |",
        "|---|---:|---:|---|",
    ]
    for exp, g in m.groupby("experiment"):
        per_trial = g.pivot_table(index="iteration", columns="trial_id", values="episode_return")
        curve = per_trial.rolling(smooth, min_periods=1).mean()
        mean, std = curve.mean(axis=1), curve.std(axis=1).fillna(0.0)
        ax.plot(mean.index, mean, label=f"{exp} ({per_trial.shape[1]} trials)")
        ax.fill_between(mean.index, mean - std, mean + std, alpha=0.2)
        k = max(1, math.ceil(0.1 * len(per_trial)))
        final = per_trial.tail(k).mean()
        spread = f" ± {final.std():.3g}" if len(final) > 1 else ""
        lines.append(
            f"| {exp} | {len(final)} | {int(g.iteration.max())} | {final.mean():.4g}{spread} |"
        )
    ax.set(xlabel="iteration", ylabel="episode return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(outdir / "returns.png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    with atomic_path(outdir / "summary.md") as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return outdir / "summary.md"


def write_report(
    paths: list[str],
    out: str,
    smooth: int = 5,
    oracle_draws: int = 3,
    reference_episodes: int = 20,
    finished_only: bool = False,
) -> Path:
    m, t = load(paths, finished_only)
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    if "delta_r" not in m.columns or m.delta_r.isna().all():
        return returns_report(m, paths, outdir, smooth)  # an env other than uavbs
    keys = sorted(m.groupby(list(GROUP)).groups)
    palette = plt.get_cmap("tab10")
    colors = {k: palette(i % 10) for i, k in enumerate(keys)}
    envs = references.group_envs(find_experiments(paths), keys)
    ref_tables = references.reference_tables(envs, reference_episodes)
    for exp in sorted(m.experiment.unique()):
        experiment_figures(m, t, exp, outdir, smooth, colors, ref_tables, envs)
    s = last_fraction_stats(m)
    refs = oracle_table(sorted(s.radio.unique()), oracle_draws)
    s = s.merge(refs, on="radio", how="left")
    s["reference_placement"] = [
        references.placement(
            ref_tables, (r.experiment, r.radio, r.reward_fn), "delta_r", r.delta_r_mean
        )
        for r in s.itertuples()
    ]
    with atomic_path(outdir / "summary.csv") as tmp:
        s.to_csv(tmp, index=False)
    lines = [
        "# uavbs report",
        "",
        f"Sources: {', '.join(str(p) for p in find_experiments(paths))}",
        "",
        "Per group: mean ± std over seeds of each trial's mean over its last 10% of iterations.",
        "",
        "| experiment | radio | reward | trials | iterations | reward | speed viol. | boundary viol. | "
        "log Σ snr | speed (m/s) | height (m) | distance (m) | Δr | sum-rate | "
        "heuristic (expected) | oracle (expected) |",
        "|---|---|---|---:|---:|---|---|---|---|---|---|---|---|---|---:|---:|",
    ]
    for _, r in s.iterrows():
        cells = [  # one seed has no spread to show
            f"{r[f'{k}_mean']:.3g}" + (f" ± {r[f'{k}_std']:.2g}" if r["trials"] > 1 else "")
            for k in TABLE_METRICS
        ]
        lines.append(
            f"| {r.experiment} | {r.radio} | {r.reward_fn} | {r.trials} | {r.iterations} | "
            + " | ".join(cells)
            + f" | {r.heuristic_expected_sum_rate:.2f} | {r.oracle_expected_sum_rate:.2f} |"
        )
    lines += [
        "",
        "## The paper's claims (spec §7)",
        "",
        "| claim | ours | verdict |",
        "|---|---|---|",
    ]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in claims(m, s, ref_tables)]
    lines += ["", *references.table_lines(ref_tables, reference_episodes)]
    text = "\n".join(lines) + "\n"
    with atomic_path(outdir / "summary.md") as tmp:
        tmp.write_text(text)
    return outdir / "summary.md"
