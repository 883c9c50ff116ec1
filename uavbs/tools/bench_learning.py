"""`uavbs bench learning`: uavbs vs sb3-contrib learning curves with equal samples (CSV + PNG)."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
from scipy import stats

from uavbs.system.results import atomic_path
from uavbs.tools.bench_trpo import FAST, SB3_CHOICES, learning_curves

# (env id, iterations, steps per env, envs, γ, λ, env kwargs): Pendulum as the field knows it,
# and the paper's high-rise task at the paper's batch of 10 000.
TASKS = (
    ("Pendulum-v1", 50, 200, 10, 0.95, 0.95, None),
    ("uavbs/UAVBS-v0", 30, 500, 20, 0.99, 0.94, {"radio": "high-rise"}),
)


# The spec defaults; λ-return value targets (sb3's choice) instead of R̂; and also sb3's
# state-independent log σ (and its orthogonal init); and the speed options (`bench.FAST`: the
# FVP on 10% of the batch, the FVP's and the value fit's big matmuls in bfloat16 where the CPU has
# it natively) alone and with those.
VARIANTS = {
    "uavbs": {},
    "uavbs (λ-returns)": {"value_target": "lambda_returns"},
    "uavbs (λ-returns, free σ)": {"value_target": "lambda_returns", "log_std": "parameter"},
    "uavbs (fast: FVP 10%, bf16)": FAST,
    "uavbs (λ-returns, free σ, fast)": {
        "value_target": "lambda_returns",
        "log_std": "parameter",
        **FAST,
    },
    # all three of sb3's choices (λ-returns, free σ, orthogonal init), with the speed options
    "uavbs (sb3's choices, fast)": {**SB3_CHOICES, **FAST},
    # the paper's settings with only the precision changed
    "uavbs (bf16)": {"fvp_matmul": "bfloat16", "value_matmul": "bfloat16"},
    # and the cheaper iterations: the FVP on every 5th state (OpenAI Baselines' choice), and also
    # 2 value-fit epochs instead of 5
    "uavbs (bf16, FVP 20%)": {
        "fvp_matmul": "bfloat16",
        "value_matmul": "bfloat16",
        "fvp_fraction": 0.2,
    },
    "uavbs (bf16, FVP 20%, 2 value epochs)": {
        "fvp_matmul": "bfloat16",
        "value_matmul": "bfloat16",
        "fvp_fraction": 0.2,
        "value_epochs": 2,
    },
}
# variant → the variant it differs from in one speed choice: compared paired by seed
PAIRS = {
    "uavbs (bf16)": "uavbs",
    "uavbs (bf16, FVP 20%)": "uavbs (bf16)",
    "uavbs (bf16, FVP 20%, 2 value epochs)": "uavbs (bf16)",
}


def run_learning_comparison(out: str, seeds: int = 3, only: str | None = None) -> Path:
    """All tasks × (uavbs variants + sb3-contrib); `only` = one variant label, merged into an
    existing learning.csv (to add a variant without re-running the others)."""
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    if only and only != "sb3-contrib" and only not in VARIANTS:
        raise ValueError(
            f"--only: unknown variant {only!r}; valid: {', '.join([*VARIANTS, 'sb3-contrib'])}"
        )
    variants = {} if only == "sb3-contrib" else {only: VARIANTS[only]} if only else VARIANTS
    frames = []
    for env_id, iters, n_steps, n_envs, gamma, lam, kwargs in TASKS:
        df = pd.DataFrame(
            learning_curves(
                env_id,
                seeds,
                iters,
                n_steps,
                n_envs,
                gamma,
                lam,
                kwargs,
                variants=variants,
                sb3=only in (None, "sb3-contrib"),
            )
        )
        df["task"] = env_id
        frames.append(df)
        print(f"{env_id}: done", flush=True)
    data = pd.concat(frames, ignore_index=True)
    if only and (outdir / "learning.csv").is_file():
        old = pd.read_csv(outdir / "learning.csv")
        kept = (old.impl != only) & (old.impl.isin(VARIANTS) | ~old.impl.str.startswith("uavbs"))
        data = pd.concat([old[kept], data], ignore_index=True)  # rows of retired variants go
    with atomic_path(outdir / "learning.csv") as tmp:
        data.to_csv(tmp, index=False)
    fig, axes = plt.subplots(1, len(TASKS), figsize=(6 * len(TASKS), 3.8))
    for ax, (task, g) in zip(axes, data.groupby("task", sort=False), strict=True):
        for impl, h in g.groupby("impl"):
            curve = h.groupby("env_steps").episode_return.agg(["mean", "std"])
            ax.plot(curve.index, curve["mean"], label=f"{impl} ({h.seed.nunique()} seeds)")
            ax.fill_between(
                curve.index, curve["mean"] - curve["std"], curve["mean"] + curve["std"], alpha=0.2
            )
        ax.set_title(task)
        ax.set_xlabel("env steps")
        ax.set_ylabel("mean episode return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(outdir / "learning.png") as tmp:
        fig.savefig(tmp, dpi=100)
    print(summarise(data))
    return outdir / "learning.png"


def summarise(data: pd.DataFrame) -> str:
    """Per task and implementation, over seeds: the mean of the last 20% of iterations'
    returns, the mean over all iterations (the area under the curve), and for uavbs rows the
    difference to sb3-contrib paired by seed (same seeds, so the same env draws) with a 95%
    t interval: an interval that contains 0 or lies above it means "at least as good". Then
    each `PAIRS` variant against its reference, the same way."""
    lines = [
        "| task | implementation | seeds | final (last 20%) | all iterations | final − sb3 (95% CI) "
        "| all − sb3 (95% CI) |",
        "|---|---|---:|---|---|---|---|",
    ]

    def per_seed(g: pd.DataFrame) -> tuple[pd.Series, pd.Series]:
        final = g[g.iteration > g.iteration.max() * 0.8].groupby("seed").episode_return.mean()
        return final, g.groupby("seed").episode_return.mean()

    def paired(a: pd.Series, b: pd.Series) -> str:
        d = (a - b).dropna()
        if len(d) < 2:
            return "—"
        half = stats.t.ppf(0.975, len(d) - 1) * d.std() / len(d) ** 0.5  # a two-sided 95% interval
        return f"{d.mean():+.1f} [{d.mean() - half:+.1f}, {d.mean() + half:+.1f}]"

    for task, t in data.groupby("task", sort=False):
        ref = per_seed(t[t.impl == "sb3-contrib"]) if (t.impl == "sb3-contrib").any() else None
        for impl, g in t.groupby("impl", sort=False):
            final, whole = per_seed(g)
            vs = ref is not None and impl != "sb3-contrib"
            diff = [paired(final, ref[0]), paired(whole, ref[1])] if vs else ["—", "—"]
            lines.append(
                f"| {task} | {impl} | {len(final)} | {final.mean():.1f} ± {final.std():.1f} "
                f"| {whole.mean():.1f} ± {whole.std():.1f} | {diff[0]} | {diff[1]} |"
            )
    pairs = [
        (task, low, high)
        for task, t in data.groupby("task", sort=False)
        for low, high in PAIRS.items()
        if {low, high} <= set(t.impl)
    ]
    if pairs:
        lines += [
            "",
            "| task | variant − its reference | seeds | final (95% CI) | all iterations (95% CI) |",
            "|---|---|---:|---|---|",
        ]
    for task, low, high in pairs:
        t = data[data.task == task]
        (f_low, w_low), (f_high, w_high) = per_seed(t[t.impl == low]), per_seed(t[t.impl == high])
        n = len((f_low - f_high).dropna())
        lines.append(
            f"| {task} | {low} − {high} | {n} | {paired(f_low, f_high)} | {paired(w_low, w_high)} |"
        )
    return "\n".join(lines)
