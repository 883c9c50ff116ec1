"""The claim-by-claim check of spec §7: Welch's t-tests over seeds, and where each agent stands
between the reference policies."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from uavbs.tools import references
from uavbs.tools.references import GROUP

RADIO_ORDER = ("suburban", "urban", "dense-urban", "high-rise")


@dataclass
class GroupStat:
    mean: float
    std: float
    n: int

    def __str__(self) -> str:
        return f"{self.mean:.3g} ± {self.std:.2g}" if self.n > 1 else f"{self.mean:.3g} (1 seed)"


def first_fraction_mean(m: pd.DataFrame, metric: str, fraction: float = 0.1) -> pd.Series:
    out = {}
    for key, g in m.groupby(list(GROUP)):
        vals = [
            tr[tr.iteration <= max(1, math.ceil(fraction * tr.iteration.max()))][metric].mean()
            for _, tr in g.groupby("trial_id")
        ]
        out[key] = float(np.mean(vals))
    return pd.Series(out)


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
    """The claims of spec §7 that the data covers; with `refs` (reference tables by group), each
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
                    _approach_verdict(last.mean, start, refs.get((rew, "high-rise", rw))),
                )
            )
    return out + [
        _placed(
            (f"Δr ≈ 0.4 under {rw} (high-rise)", *_near(hr("delta_r", rw), 0.4)),
            where("delta_r", rw),
        )
        for rw in ("r1", "r2")
    ]


def _approach_verdict(last: float, start: float, table: pd.DataFrame | None) -> str:
    """Approaching means ending nearer than the first iterations and nearer than hovering where
    the UAV starts: a distance that falls from a flight to the wall, but stays farther than
    the start, is not an approach."""
    if not last < start:
        return "does not hold"
    if table is not None and "distance" in table.columns:
        hover = float(table.loc[references.HOVER, "distance"])
        if not last < hover:
            return f"does not hold (it falls, but stays farther than hovering at the start: {hover:.0f} m)"
    return "holds"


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
