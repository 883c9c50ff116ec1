"""`uavbs evaluate`: a trained policy's mean-action episodes beside the reference policies.

Loads a trial's checkpoint (the latest, or the one of `--iteration`), runs `--episodes` episodes
from `--seed` (optionally every one from `--start x,y,h`), runs every reference policy
(`uavbs.sim.policies.REFERENCES`: hover, fly-to-cluster, the RSS rule, the RSS Bayes filter with
the model's and with a calibrated RSS profile) on the same draws, and writes
`trajectories.parquet` (one row per policy, episode and step), `summary.csv` (one row per
policy: reward per slot, Δr, final distance, the share of episodes within 300 m at the end and
the first slot within it) and `trajectories.png` (the paths, one panel per policy).
`--set env.FIELD=VALUE` changes the trained trials' env config before their episodes (e.g.
`env.belief_profile=calibrated`).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from uavbs.config import ConfigError, EnvConfig, TrialConfig, build, parse_override, world_of
from uavbs.learn.histogram import ODOMETRY
from uavbs.learn.nets import GaussianPolicy, HistogramGaussianPolicy, make_policy
from uavbs.sim.actions import toward, velocity_to_action
from uavbs.sim.env import UAVBSVectorEnv
from uavbs.sim.policies import REFERENCES
from uavbs.system.checkpoint import CHECKPOINT_FILE, CheckpointError, load_policy
from uavbs.system.evaluation import (
    NEAR_M,
    by_start_distance,
    evaluate_reference,
    start_band_columns,
    summarise,
)
from uavbs.system.export import POLICIES
from uavbs.system.results import TUNE_DIR, atomic_path
from uavbs.system.sampler import env_dims, mean_actions, run_episodes
from uavbs.system.schema import EVAL_EPISODE, STEP
from uavbs.tools.figures import cluster_centers_of


def result_labels(paths: list[str]) -> list[str]:
    """The shortest trailing part of each path that tells them apart (`a/exp`, `b/exp`; one
    part when the folder names differ), so that no two experiments share a policy's name."""
    parts = [Path(p).resolve().parts for p in paths]
    for k, q in enumerate(parts):
        if q in parts[:k]:
            raise ConfigError(f"{paths[k]}: the same results given twice")
    for k in range(1, max(map(len, parts)) + 1):
        labels = ["/".join(q[-k:]) for q in parts]
        if len(set(labels)) == len(labels):
            return labels
    raise AssertionError("distinct resolved paths have distinct full paths")


def find_checkpoints(
    path: str, trial: str | list[str] | None, iteration: int | None
) -> dict[str, Path]:
    """{trial id: checkpoint or policy file} under an experiment folder (its Tune checkpoints in
    `tune/`, or an export's final policies in `policies/`), or the file given; `trial`: only the
    trials whose id contains it (or one of them, for a list)."""
    p = Path(path)
    if p.is_file():
        return {p.stem if p.parent.name == POLICIES else p.parent.parent.name: p}
    wanted = [trial] if isinstance(trial, str) else list(trial or [])
    if (p / POLICIES).is_dir():
        found = _exported(p / POLICIES, wanted, iteration)
    elif (p / TUNE_DIR).is_dir():
        found = _checkpointed(p / TUNE_DIR, wanted, iteration)
    else:
        raise FileNotFoundError(
            f"{p}: neither a checkpoint file nor an experiment folder (no tune/ or {POLICIES}/)"
        )
    if not found:
        raise FileNotFoundError(
            f"{p}: no trial checkpoint" + (f" matching {' or '.join(wanted)}" if wanted else "")
        )
    return found


def _checkpointed(tune: Path, wanted: list[str], iteration: int | None) -> dict[str, Path]:
    found: dict[str, Path] = {}
    for trial_dir in sorted(d for d in tune.iterdir() if d.is_dir()):
        if wanted and not any(w in trial_dir.name for w in wanted):
            continue
        files = {
            int(m[1]): f
            for f in trial_dir.glob("checkpoint_*/*.pt")
            if (m := CHECKPOINT_FILE.match(f.name))
        }
        if not files:
            continue
        it = max(files) if iteration is None else iteration
        if it not in files:
            raise CheckpointError(
                f"{trial_dir}: no checkpoint of iteration {it} (has {sorted(files)})"
            )
        found[trial_dir.name] = files[it]
    return found


def _exported(policies: Path, wanted: list[str], iteration: int | None) -> dict[str, Path]:
    found = {
        f.stem: f
        for f in sorted(policies.glob("*.pt"))
        if not wanted or any(w in f.stem for w in wanted)
    }
    if iteration is not None:
        for f in found.values():
            last = load_policy(f)["iteration"]
            if last != iteration:
                raise CheckpointError(
                    f"{f}: an export keeps the final policy only (iteration {last})"
                )
    return found


def parse_start(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        x, y, h = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--start: expected x,y,h in metres, got {text!r}") from None
    return x, y, h


def parse_env_overrides(texts: list[str] | None) -> dict[str, Any]:
    """`--set env.FIELD=VALUE` options: {FIELD: VALUE}, each naming an `EnvConfig` field."""
    out: dict[str, Any] = {}
    for text in texts or []:
        key, value = parse_override(text)
        section, _, field = key.partition(".")
        if section != "env" or field not in EnvConfig.model_fields:
            raise ConfigError(f"--set {key}: evaluate overrides env.FIELD, an EnvConfig field")
        out[field] = value
    return out


def load_trained(
    path: Path,
    episodes: int,
    start: tuple[float, float, float] | None = None,
    env_overrides: dict[str, Any] | None = None,
) -> tuple[TrialConfig, UAVBSVectorEnv, GaussianPolicy]:
    """The checkpoint's (config with its env as evaluated, `episodes` envs, frozen policy).
    `env_overrides` change its env config (e.g. the belief filter's profile) before the run."""
    state = load_policy(path)
    cfg = TrialConfig.model_validate_json(state["config"])
    updates = dict(env_overrides or {}) | ({} if start is None else {"start": start})
    env_cfg = (
        build(EnvConfig, {**cfg.env.model_dump(), **updates}, "--start/--set")
        if updates
        else cfg.env
    )
    env = UAVBSVectorEnv(episodes, config=env_cfg)
    trained_with, now = state.get("belief_profile", ""), env.belief and env.belief.profile.digest()
    if trained_with and now and trained_with != now:
        warnings.warn(
            f"{path}: trained with belief profile {trained_with}, evaluated with {now} (the "
            "calibration campaign or the radio model changed since, or --set changed the world)",
            stacklevel=2,
        )
    obs_dim, act_dim, policy_dim = env_dims(env)
    policy = make_policy(obs_dim, act_dim, cfg.trpo, policy_dim)
    try:
        policy.load_state_dict(state["policy"])
    except (KeyError, RuntimeError) as err:
        raise CheckpointError(f"{path}: its policy does not fit its own config ({err})") from None
    policy.requires_grad_(False)
    return cfg.model_copy(update={"env": env_cfg}), env, policy


STEER = ("mode", "mean")  # `--steer`: the point of a learned filter's posterior flown towards


def posterior_steering(
    policy: GaussianPolicy, env: UAVBSVectorEnv, point: str
) -> Callable[[np.ndarray], np.ndarray]:
    """The Bayes filter policy's controller on a learned histogram filter's posterior, for
    `run_episodes`: each slot the trained cell takes the policy's input, and the UAV flies at
    h_max towards the posterior's most likely cell (`mode`) or its mean (`mean`) by `toward`;
    the trunk and the heads are not used. What the learned memory is worth to the filter's own
    controller."""
    if not isinstance(policy, HistogramGaussianPolicy):
        raise ConfigError(
            f"--steer: the policy has no posterior to steer by ({type(policy).__name__})"
        )
    if point not in STEER:
        raise ConfigError(f"--steer: one of {', '.join(STEER)} (got {point!r})")
    cell, state = policy.cell, policy.initial_state(env.num_envs)
    half_width = env.cfg.area_half_width

    def act(obs: np.ndarray) -> np.ndarray:
        nonlocal state
        with torch.no_grad():
            x = policy.policy_input(torch.from_numpy(obs))
            state, summary = cell.step(x, state)
            if point == "mode":
                logits = cell.prior + state[:, : cell.cells]
                offset = cell.mode_offset(logits, x[:, -ODOMETRY : -ODOMETRY + 2])
            else:
                offset = summary[:, :2]  # the posterior mean minus the UAV's odometry
        h = env.state.uav[:, 2]
        return velocity_to_action(
            toward(offset.double().numpy() * half_width, h, env.cfg), env.cfg, h
        )

    return act


def evaluate_checkpoint(
    path: Path,
    episodes: int,
    seed: int,
    start: tuple[float, float, float] | None,
    env_overrides: dict[str, Any] | None = None,
    steer: str | None = None,
) -> tuple[TrialConfig, pd.DataFrame]:
    """The checkpoint's policy (mean action; with `steer`, its posterior flown by
    `posterior_steering`) on `episodes` episodes: (its config, trajectories)."""
    cfg, env, policy = load_trained(path, episodes, start, env_overrides)
    act = (
        mean_actions(policy, episodes) if steer is None else posterior_steering(policy, env, steer)
    )
    return cfg, run_episodes(env, seed, act).to_pandas()


def evaluate(
    path: str | list[str],
    out: str,
    trial: str | list[str] | None = None,
    iteration: int | None = None,
    episodes: int = 20,
    seed: int = 10_000,
    start: str | None = None,
    overrides: list[str] | None = None,
    placements: int = 0,
    steer: str | None = None,
) -> pd.DataFrame:
    """Evaluate every matching trial of the experiments `path` and the references once per world
    (labelled with its radio and reward when there are several); write the parquet, the CSV and
    the figure; return the summary. `placements` > 0: as many cluster centres drawn from `seed`
    (`draw_placements`), `episodes` episodes at each from its own seed, a summary row per policy
    and placement, and one per policy over all (`placement` "all": the mean, and the worst
    quadrant of the square's mean Δr). `steer`: each trained policy's learned posterior flown by
    the filter's controller instead (`posterior_steering`), labelled so."""
    if episodes < 1:
        raise ConfigError(f"--episodes: at least 1 episode per policy (got {episodes})")
    if Path(out).exists() and not Path(out).is_dir():
        raise ConfigError(f"--out {out}: a file, not a folder")
    paths = [path] if isinstance(path, str) else list(path)
    where, env_overrides = parse_start(start), parse_env_overrides(overrides)
    names = result_labels(paths)
    tag = "" if steer is None else f", steered to its posterior's {steer}"
    files = [
        ((tid if len(paths) == 1 else f"{name}/{tid}") + tag, tid, file)
        for p, name in zip(paths, names, strict=True)
        for tid, file in find_checkpoints(p, trial, iteration).items()
    ]
    if placements:
        if "cluster_center" in env_overrides:
            raise ConfigError(
                "--placements draws the cluster centres: drop --set env.cluster_center"
            )
        trained_env = TrialConfig.model_validate_json(load_policy(files[0][2])["config"]).env
        centers = draw_placements(placements, seed, trained_env)
        passes = [
            (seed + 1 + p * episodes, env_overrides | {"cluster_center": c}, p, c)
            for p, c in enumerate(centers)
        ]
    else:
        passes = [(seed, env_overrides, None, None)]
    frames, rows, first_env = [], [], None
    for pass_seed, pass_overrides, placement, c in passes:
        f, r, env = _one_pass(files, episodes, pass_seed, where, pass_overrides, steer)
        if placement is None:
            frames, rows = frames + f, rows + r
        else:
            where_c = {"cluster_x": c[0], "cluster_y": c[1], "quadrant": quadrant(*c)}
            frames += [x.assign(placement=placement) for x in f]
            rows += [x | {"placement": placement, **where_c} for x in r]
        first_env = first_env or env
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    order = ["policy", *(["placement"] if placements else []), EVAL_EPISODE, STEP]
    traj = pd.concat(frames, ignore_index=True).sort_values(order)
    summary = pd.DataFrame(rows)
    if placements:
        summary = pd.concat([summary, over_placements(summary)], ignore_index=True)
        # over all placements, each start band pools its episodes (not a mean of the placements')
        pooled = {
            p: by_start_distance(g, ("placement", EVAL_EPISODE)) for p, g in traj.groupby("policy")
        }
        every = summary.placement == "all"
        for col in start_band_columns():
            summary.loc[every, col] = [pooled[p][col] for p in summary.policy[every]]
    for name, frame, write in (
        ("trajectories.parquet", traj, lambda f, p: f.to_parquet(p, index=False)),
        ("summary.csv", summary, lambda f, p: f.to_csv(p, index=False)),
    ):
        with atomic_path(outdir / name) as tmp:
            write(frame, tmp)
    policies = list(dict.fromkeys(summary.policy))
    plot_paths(traj, policies, first_env, outdir / "trajectories.png")
    return summary


def _one_pass(
    files: list[tuple[str, str, Path]],
    episodes: int,
    seed: int,
    where: tuple[float, float, float] | None,
    env_overrides: dict[str, Any],
    steer: str | None = None,
) -> tuple[list[pd.DataFrame], list[dict[str, Any]], EnvConfig]:
    """Every trained policy, then every reference once per world, on `episodes` episodes from
    `seed`: (trajectory frames, summary rows, the first trained env config)."""
    trained = []
    for label, tid, file in files:
        cfg, traj = evaluate_checkpoint(file, episodes, seed, where, env_overrides, steer)
        trained.append((label, tid, cfg, traj))
    # what decides a reference's episodes: the world, not the observation and action options
    # (the references fly the same in every parameterisation, tested)
    worlds = {world_of(cfg.env).model_dump_json(): cfg.env for *_, cfg, _ in trained}
    frames, rows = [], []
    for label, tid, cfg, traj in trained:
        world = {"radio": cfg.env.radio, "reward_fn": cfg.env.reward}
        frames.append(traj.assign(policy=f"trained ({label})", trial_id=tid))
        rows.append({"policy": f"trained ({label})", "trial_id": tid, **world, **summarise(traj)})
    for env in worlds.values():
        tag = f" ({env.radio}, {env.reward})" if len(worlds) > 1 else ""
        world = {"radio": env.radio, "reward_fn": env.reward}
        for name in REFERENCES:
            ref = evaluate_reference(name, env, episodes, seed).to_pandas()
            frames.append(ref.assign(policy=name + tag, trial_id=""))
            rows.append({"policy": name + tag, "trial_id": "", **world, **summarise(ref)})
    return frames, rows, trained[0][2].env


def draw_placements(n: int, seed: int, env: EnvConfig) -> list[tuple[float, float]]:
    """`n` cluster centres uniform over the square less a margin of the cluster radius, as
    `cluster_center: random` draws them, from a generator of `seed`."""
    margin = env.area_half_width - env.cluster_radius
    rng = np.random.default_rng(seed)
    return [(float(x), float(y)) for x, y in rng.uniform(-margin, margin, (n, 2))]


def quadrant(x: float, y: float) -> str:
    """The square's quadrant of a point: NE, NW, SW or SE."""
    return ("N" if y >= 0 else "S") + ("E" if x >= 0 else "W")


def over_placements(summary: pd.DataFrame) -> pd.DataFrame:
    """Per policy, the mean of every number over the placements (`placement` "all"), and
    `worst_quadrant_delta_r`: the lowest of the quadrants' mean Δr (a quadrant by where the
    placement's centre lies), with `worst_quadrant` naming it."""
    rows = []
    for policy, g in summary.groupby("policy", sort=False):
        row = {"policy": policy, "placement": "all"}
        for col in g.columns:
            if col in ("policy", "placement"):
                continue
            values = g[col]
            row[col] = values.mean() if pd.api.types.is_numeric_dtype(values) else values.iloc[0]
        by_quadrant = g.groupby("quadrant").delta_r.mean()
        row["worst_quadrant"], row["worst_quadrant_delta_r"] = (
            by_quadrant.idxmin(),
            by_quadrant.min(),
        )
        rows.append(row)
    return pd.DataFrame(rows)


def plot_paths(traj: pd.DataFrame, policies: list[str], env: EnvConfig, path: Path) -> None:
    """Top-down paths of every episode, one panel per policy (in that order), the cluster in green."""
    import matplotlib.pyplot as plt

    cols = min(4, len(policies))
    rows = -(-len(policies) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.7 * rows), squeeze=False)
    L = env.area_half_width
    for ax, policy in zip(axes.flat, policies, strict=False):
        ax.add_patch(plt.Rectangle((-L, -L), 2 * L, 2 * L, fill=False, ls="--", color="grey"))
        mine = traj[traj.policy == policy]
        for c in cluster_centers_of(mine, env.fixed_center):
            ax.add_patch(plt.Circle(c, NEAR_M, color="tab:green", alpha=0.3))
        episode = [c for c in ("placement", EVAL_EPISODE) if c in mine.columns]
        for _, ep in mine.groupby(episode):
            ax.plot(ep.x, ep.y, lw=0.7, alpha=0.7)
            ax.plot(ep.x.iloc[0], ep.y.iloc[0], "k.", ms=3)
        ax.set(xlim=(-1.05 * L, 1.05 * L), ylim=(-1.05 * L, 1.05 * L), aspect="equal")
        ax.set_title(policy, fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(policies) :]:
        ax.axis("off")
    fig.suptitle(
        f"evaluation episodes, top-down (dots: starts; green: {NEAR_M:.0f} m around each "
        "episode's cluster centre)",
        fontsize=9,
    )
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def summary_table(summary: pd.DataFrame) -> str:
    """The summary as markdown; over placements, their means and the worst quadrant's Δr."""
    placed = "placement" in summary.columns
    if placed:
        summary = summary[summary.placement == "all"]
    near = f"within {NEAR_M:.0f} m at the end"
    head = f"| policy | reward / slot | Δr | final distance (m) | {near} | first slot within |"
    head += " Δr by start ≤ 1 / 1–2 / 2–3 / > 3 km |"
    lines = [
        head + (" worst quadrant: Δr |" if placed else ""),
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    lines[1] += "---:|" if placed else ""
    bands = start_band_columns()
    for r in summary.itertuples():
        by_start = " / ".join(f"{getattr(r, c):.2f}" for c in bands)
        lines.append(
            f"| {r.policy} | {r.reward:.2f} | {r.delta_r:.3f} | {r.final_distance:.0f} | "
            f"{r.near_at_end:.0%} | {r.first_near_slot:.0f} | {by_start} |"
            + (f" {r.worst_quadrant}: {r.worst_quadrant_delta_r:.3f} |" if placed else "")
        )
    return "\n".join(lines)
