"""`uavbs report`: the paper's figures, a summary table and a claim-by-claim check, from parquet.

Input: experiment folders (holding `metrics/`) or storage folders that contain several.
Curves are grouped by (experiment, radio, reward function): the mean over seeds per
iteration with a ±1 std band. Partial results of a running experiment are fine; every
legend says how many trials and iterations it holds.
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from scipy import stats

from uavbs.tools import references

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
GROUP = ("experiment", "radio", "reward_fn")
RADIO_ORDER = ("suburban", "urban", "dense-urban", "high-rise")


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


def load(paths: list[str]) -> tuple[pd.DataFrame, pd.DataFrame]:
    metrics, traj = [], []
    for exp in find_experiments(paths):
        m = pd.read_parquet(exp / "metrics")
        m["experiment"] = exp.name
        metrics.append(m)
        if (exp / "trajectories").is_dir():
            t = pd.read_parquet(exp / "trajectories")
            t["experiment"] = exp.name
            traj.append(t)
    return pd.concat(metrics, ignore_index=True), (
        pd.concat(traj, ignore_index=True) if traj else pd.DataFrame()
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
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
        top.add_patch(plt.Circle(center, radius, color="tab:green", alpha=0.35))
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
        "fly to the cluster (dashed) and the RSS rule (dash-dot) from the same starts",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


@dataclass
class GroupStat:
    mean: float
    std: float
    n: int

    def __str__(self) -> str:
        return f"{self.mean:.3g} ± {self.std:.2g}"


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


def first_fraction_mean(m: pd.DataFrame, metric: str, fraction: float = 0.1) -> pd.Series:
    out = {}
    for key, g in m.groupby(list(GROUP)):
        vals = [
            tr[tr.iteration <= max(1, math.ceil(fraction * tr.iteration.max()))][metric].mean()
            for _, tr in g.groupby("trial_id")
        ]
        out[key] = float(np.mean(vals))
    return pd.Series(out)


def oracle_table(radios: list[str], draws: int = 3) -> pd.DataFrame:
    from uavbs.config import EnvConfig
    from uavbs.sim.env import users_in_disk
    from uavbs.sim.reference import oracle_hover

    rows = []
    for radio in radios:
        cfg = EnvConfig(radio=radio)
        h, o = [], []
        for d in range(draws):
            rng = np.random.default_rng(1000 + d)
            users = users_in_disk(
                cfg.cluster_center,
                cfg.cluster_radius,
                rng.random(cfg.num_users),
                rng.random(cfg.num_users),
            )
            res = oracle_hover(cfg, users, samples=192)
            h.append(res.heuristic_sum_rate)
            o.append(res.sum_rate)
        rows.append(
            {
                "radio": radio,
                "heuristic_expected_sum_rate": np.mean(h),
                "oracle_expected_sum_rate": np.mean(o),
            }
        )
    return pd.DataFrame(rows)


def _cell(s: pd.DataFrame, exp: str, radio: str, reward: str, metric: str) -> GroupStat | None:
    r = s[(s.experiment == exp) & (s.radio == radio) & (s.reward_fn == reward)]
    if r.empty:
        return None
    return GroupStat(
        float(r[f"{metric}_mean"].iloc[0]), float(r[f"{metric}_std"].iloc[0]), int(r.trials.iloc[0])
    )


def _no_test(*stats: GroupStat) -> str | None:
    """Why no verdict can be given (fewer than two seeds, or no spread), or None."""
    if any(st.n < 2 for st in stats):
        return f"no test possible ({min(st.n for st in stats)} seed per group; needs ≥ 2)"
    if all(st.std == 0 for st in stats):
        return "no test possible (zero spread over seeds)"
    return None


def _compare(
    a: GroupStat | None, b: GroupStat | None, relation: str, rel_tol: float = 0.1
) -> tuple[str, str]:
    """(our numbers, verdict) for a ? b: '>' a larger by Welch's t-test (two-sided p < 0.05),
    '≈' means within rel_tol of each other."""
    if a is None or b is None:
        return "—", "not run"
    if reason := _no_test(a, b):
        return f"{a} vs {b}", reason
    t, p = stats.ttest_ind_from_stats(a.mean, a.std, a.n, b.mean, b.std, b.n, equal_var=False)
    text = f"{a} vs {b} (Welch t = {t:.1f}, p = {p:.2g})"
    if relation == "≈":
        ok = abs(a.mean - b.mean) <= rel_tol * max(abs(a.mean), abs(b.mean))
        return text, "holds" if ok else "does not hold"
    ok = a.mean > b.mean
    verdict = "holds" if ok and p < 0.05 else ("holds weakly (p ≥ 0.05)" if ok else "does not hold")
    return text, verdict


def _near(d: GroupStat | None, target: float, tol: float = 0.1) -> tuple[str, str]:
    if d is None:
        return "—", "not run"
    if reason := _no_test(d):
        return str(d), reason
    return str(d), "holds" if abs(d.mean - target) <= tol else "does not hold"


Claim = tuple[str, str, str]  # (the paper's statement, our numbers, verdict)


def claims(m: pd.DataFrame, s: pd.DataFrame, refs: dict | None = None) -> list[Claim]:
    """The claims of SPEC §7 that the data covers; with `refs` (reference tables by group), each
    claim about reward, rate, distance or Δr says where the agent stands from hover to fly-to."""
    refs = refs or {}
    exps = list(s.experiment.unique())
    rew = next((e for e in exps if set(s[s.experiment == e].reward_fn) >= {"r1", "r2"}), None)
    rad = next(
        (e for e in exps if set(s[s.experiment == e].radio) >= {"high-rise", "suburban"}), None
    )
    out = _reward_claims(m, s, rew, refs) if rew else []
    out += _radio_claims(s, rad, refs) if rad else []
    return out + _beyond_claims(s)


def _placed(claim: tuple[str, str, str], where: str) -> Claim:
    return (claim[0], claim[1] + where, claim[2])


def _where(
    s: pd.DataFrame, refs: dict, exp: str, groups: list[tuple[str, str]], metric: str
) -> str:
    """'; <label> (hover …, fly-to …: the agent at x of the way)' for each (radio, reward) group."""
    parts = []
    for radio, rw in groups:
        stat = _cell(s, exp, radio, rw, metric)
        text = references.placement(refs, (exp, radio, rw), metric, stat.mean) if stat else ""
        if text:
            parts.append(f"; {radio} {rw}{text}")
    return "".join(parts)


def _reward_claims(m: pd.DataFrame, s: pd.DataFrame, rew: str, refs: dict) -> list[Claim]:
    """r1 against r2 in high-rise (the paper's Figs. 1 and 2, first experiment)."""

    def hr(metric: str, rw: str) -> GroupStat | None:
        return _cell(s, rew, "high-rise", rw, metric)

    def where(metric: str, *rws: str) -> str:
        return _where(s, refs, rew, [("high-rise", rw) for rw in rws], metric)

    out = [
        _placed(
            (
                "r1 and r2 reach similar average reward (high-rise)",
                *_compare(hr("reward", "r1"), hr("reward", "r2"), "≈"),
            ),
            where("reward", "r1", "r2"),
        ),
        (
            "r1 and r2 gather similar RSS, log Σ rss/σ²",
            *_compare(hr("log_sum_snr", "r1"), hr("log_sum_snr", "r2"), "≈"),
        ),
        (
            "r1 keeps the search-area boundary better (boundary violation: r2 vs r1)",
            *_compare(hr("boundary_violation", "r2"), hr("boundary_violation", "r1"), ">"),
        ),
        ("r1 flies faster than r2", *_compare(hr("speed", "r1"), hr("speed", "r2"), ">")),
    ]
    first = first_fraction_mean(m[m.experiment == rew], "distance")
    for rw in ("r1", "r2"):
        last, start = hr("distance", rw), first.get((rew, "high-rise", rw))
        if last is not None and start is not None:
            out.append(
                (
                    f"{rw} approaches the cluster (distance falls during training)",
                    f"first 10%: {start:.0f} m → last 10%: {last} m" + where("distance", rw),
                    "holds" if last.mean < start else "does not hold",
                )
            )
    return out + [
        _placed(
            (f"Δr ≈ 0.4 under {rw} (high-rise)", *_near(hr("delta_r", rw), 0.4)),
            where("delta_r", rw),
        )
        for rw in ("r1", "r2")
    ]


def _radio_claims(s: pd.DataFrame, rad: str, refs: dict) -> list[Claim]:
    """Suburban against high-rise under r1 (the paper's second experiment)."""

    def r1(metric: str, radio: str) -> GroupStat | None:
        return _cell(s, rad, radio, "r1", metric)

    def where(metric: str, *radios: str) -> str:
        return _where(s, refs, rad, [(radio, "r1") for radio in radios], metric)

    out = [
        _placed(
            (
                f"suburban earns more {name} than high-rise (r1)",
                *_compare(r1(metric, "suburban"), r1(metric, "high-rise"), ">"),
            ),
            where(metric, "suburban", "high-rise") if metric != "log_sum_snr" else "",
        )
        for metric, name in (("reward", "reward"), ("log_sum_snr", "RSS"), ("sum_rate", "rate"))
    ]
    out.append(
        (
            "suburban flies higher than high-rise",
            *_compare(r1("h", "suburban"), r1("h", "high-rise"), ">"),
        )
    )
    out.append(
        _placed(
            (
                "suburban stays farther from the cluster centre",
                *_compare(r1("distance", "suburban"), r1("distance", "high-rise"), ">"),
            ),
            where("distance", "suburban", "high-rise"),
        )
    )
    for radio, target in (("suburban", 0.6), ("high-rise", 0.4)):
        claim = (f"Δr ≈ {target} in {radio}", *_near(r1("delta_r", radio), target))
        out.append(_placed(claim, where("delta_r", radio)))
    return out


def _beyond_claims(s: pd.DataFrame) -> list[Claim]:
    """(beyond the paper) the trend over all four radios."""
    out: list[Claim] = []
    by_radio = s[s.reward_fn == "r1"].groupby("radio")
    present = [r for r in RADIO_ORDER if r in by_radio.groups]
    if len(present) >= 3:
        for metric, name in (("h", "height"), ("distance", "distance")):
            vals = [float(by_radio.get_group(r)[f"{metric}_mean"].mean()) for r in present]
            mono = all(a >= b for a, b in itertools.pairwise(vals))
            out.append(
                (
                    f"(beyond the paper) {name} falls monotonically from {present[0]} to {present[-1]}",
                    ", ".join(f"{r} {v:.0f}" for r, v in zip(present, vals, strict=True)),
                    "holds" if mono else "does not hold",
                )
            )
    return out


def _experiment_figures(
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


def write_report(
    paths: list[str], out: str, smooth: int = 5, oracle_draws: int = 3, reference_episodes: int = 20
) -> Path:
    m, t = load(paths)
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    keys = sorted(m.groupby(list(GROUP)).groups)
    palette = plt.get_cmap("tab10")
    colors = {k: palette(i % 10) for i, k in enumerate(keys)}
    envs = references.group_envs(find_experiments(paths), keys)
    ref_tables = references.reference_tables(envs, reference_episodes)
    for exp in sorted(m.experiment.unique()):
        _experiment_figures(m, t, exp, outdir, smooth, colors, ref_tables, envs)
    s = last_fraction_stats(m)
    refs = oracle_table(sorted(s.radio.unique()), oracle_draws)
    s = s.merge(refs, on="radio", how="left")
    s["reference_placement"] = [
        references.placement(
            ref_tables, (r.experiment, r.radio, r.reward_fn), "delta_r", r.delta_r_mean
        )
        for r in s.itertuples()
    ]
    tmp = outdir / ".summary.csv.tmp"
    s.to_csv(tmp, index=False)
    os.replace(tmp, outdir / "summary.csv")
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
        cells = [
            f"{r[f'{k}_mean']:.3g} ± {r[f'{k}_std']:.2g}"
            for k in (
                "reward",
                "speed_violation",
                "boundary_violation",
                "log_sum_snr",
                "speed",
                "h",
                "distance",
                "delta_r",
                "sum_rate",
            )
        ]
        lines.append(
            f"| {r.experiment} | {r.radio} | {r.reward_fn} | {r.trials} | {r.iterations} | "
            + " | ".join(cells)
            + f" | {r.heuristic_expected_sum_rate:.2f} | {r.oracle_expected_sum_rate:.2f} |"
        )
    lines += [
        "",
        "## The paper's claims (SPEC §7)",
        "",
        "| claim | ours | verdict |",
        "|---|---|---|",
    ]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in claims(m, s, ref_tables)]
    lines += ["", *references.table_lines(ref_tables, reference_episodes)]
    text = "\n".join(lines) + "\n"
    tmp = outdir / ".summary.md.tmp"
    tmp.write_text(text)
    os.replace(tmp, outdir / "summary.md")
    return outdir / "summary.md"
