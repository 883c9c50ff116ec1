"""`uavbs bench trpo`: seconds per TRPO iteration of uavbs's variants and sb3-contrib's, in one
process; and the learning curves `uavbs bench learning` compares."""

from __future__ import annotations

import statistics
import time

import numpy as np

# The speed options together: the FVP on a tenth of the batch, the big matmuls of the FVP and
# of the value fit in bfloat16 (mixed precision) where the CPU multiplies it natively, and (with
# ≥ 2 threads) the value fit beside the policy step; `uavbs bench learning` checks what they cost.
FAST: dict[str, object] = {
    "fvp_fraction": 0.1,
    "fvp_matmul": "auto",
    "value_matmul": "auto",
    "concurrent_value_fit": True,
}
# sb3-contrib's algorithmic choices where the paper's differ: λ-return value targets, a free
# (state-independent) log σ and orthogonal init.
SB3_CHOICES: dict[str, object] = {
    "value_target": "lambda_returns",
    "log_std": "parameter",
    "init": "orthogonal",
}


# The recurrent navigator's policy: a GRU on the RSS and the odometry, a 64-64 tanh trunk
RECURRENT: dict[str, object] = {
    "policy": "gru",
    "fvp": "double_backprop",
    "recurrent_size": 64,
    "hidden_sizes": (64, 64),
}
AUX_CHUNKS: dict[str, object] = {"bptt_length": 50, "fvp_fraction": 0.2, "aux_epochs": 2}
# configs/navigator-recurrent-histogram.yaml's policy and learner
HISTOGRAM: dict[str, object] = {
    "policy": "histogram",
    "bptt_length": 0,
    "fvp_fraction": 0.2,
    "aux_epochs": 4,
    "aux_minibatch_chunks": 20,
    "aux_posterior_weight": 1.0,
    "aux_owns_cell": True,
    "aux_clones_policy": True,
}


def paper_trial(env: dict[str, object] | None = None, **trpo: object) -> object:
    from uavbs.config import TrialConfig

    return TrialConfig.model_validate(
        {
            "seed": 0,
            "env": env or {},
            "rollout": {"num_workers": 1, "num_envs_per_worker": 20},  # 20 whole episodes
            "trpo": {"batch_size": 10000, **trpo},
        }
    )


def trpo_variants() -> list[tuple[str, dict[str, object]]]:
    """(label, trpo settings) of `bench trpo`'s uavbs rows; an `env` entry sets the env."""
    odometry = {"env": {"observe_odometry": True, "cluster_center": "random"}}
    seen = {"critic_position": True, "critic_center": True}
    privileged = {"env": {**odometry["env"], **seen}}  # the auxiliary labels
    return [
        ("uavbs (FVP on the full batch)", {}),
        (
            "uavbs (FVP on the full batch, bfloat16 FVP and value fit: the paper configs with "
            "AMX / AVX-512 BF16)",
            {"fvp_matmul": "bfloat16", "value_matmul": "bfloat16"},
        ),
        ("uavbs (FVP on 20% of the batch)", {"fvp_fraction": 0.2}),
        ("uavbs (FVP on 10% of the batch)", {"fvp_fraction": 0.1}),
        (
            "uavbs (FVP on 10%, bfloat16 value fit)",
            {"fvp_fraction": 0.1, "value_matmul": "bfloat16"},
        ),
        ("uavbs (FAST: FVP on 10%, auto-precision FVP and value fit, concurrent)", FAST),
        (
            "uavbs (FAST, sb3's choices: λ-returns, free σ, orthogonal init)",
            {**FAST, **SB3_CHOICES},
        ),
        (
            "uavbs GRU 64 + 64-64 (whole 500-slot rows through time)",
            {**RECURRENT, "bptt_length": 0, **odometry},
        ),
        ("uavbs GRU 64 + 64-64 (chunks of 50 slots)", {**RECURRENT, "bptt_length": 50, **odometry}),
        (
            "uavbs GRU 64 + 64-64 (chunks of 50, FVP on 20% of them)",
            {**RECURRENT, "bptt_length": 50, "fvp_fraction": 0.2, **odometry},
        ),
        (
            "uavbs GRU 64 + 64-64 (chunks of 50, FVP on 20%, 2 auxiliary epochs)",
            {**RECURRENT, **AUX_CHUNKS, **privileged},
        ),
        (
            "uavbs LSTM 64 + 64-64 (chunks of 50, FVP on 20%, 2 auxiliary epochs)",
            {**RECURRENT, "policy": "lstm", **AUX_CHUNKS, **privileged},
        ),
        (
            "uavbs histogram 16² + 64-64 (whole rows, FVP on 20%, 4 one-step auxiliary epochs, cross-entropy)",
            {**RECURRENT, **HISTOGRAM, **privileged},
        ),
    ]


class _PassThroughActions:
    """Gymnasium wrapper factory: a ±1000 action box (sb3 needs finite bounds), so sb3 (which clips Box actions
    before `env.step`) hands the env the raw action and the env's penalties stay the MDP's."""

    @staticmethod
    def wrap(env: object) -> object:
        import gymnasium as gym

        class PassThrough(gym.ActionWrapper):
            def __init__(self, e: gym.Env):
                super().__init__(e)
                self.action_space = gym.spaces.Box(-1e3, 1e3, e.action_space.shape, np.float32)

            def action(self, action: np.ndarray) -> np.ndarray:
                return action

        return PassThrough(env)


def make_sb3(
    env_id: str,
    n_envs: int,
    n_steps: int,
    seed: int,
    gamma: float = 0.99,
    lam: float = 0.94,
    max_kl: float = 0.02,
    hidden: tuple[int, ...] = (400, 300),
    env_kwargs: dict | None = None,
) -> object:
    """sb3-contrib TRPO with uavbs's settings: same nets (tanh), δ (on the same mean KL), λ, γ, CG
    10/0.1, line search 0.8/10, value fit 5 epochs of minibatch 256 at lr 1e-3, normalised advantages."""
    import gymnasium as gym
    import torch
    from sb3_contrib import TRPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    import uavbs  # noqa: F401

    def one() -> gym.Env:
        e = gym.make(env_id, **(env_kwargs or {}))
        return Monitor(_PassThroughActions.wrap(e) if env_id.startswith("uavbs/") else e)

    venv = DummyVecEnv([one] * n_envs)
    venv.seed(seed)
    # sb3-contrib's TRPO constrains kl_divergence(new, old).mean() over an [N, d] tensor of
    # per-dimension KLs, i.e. the mean KL divided by the action dimension d (its Fisher on a
    # log-std is 2/d, not 2). target_kl = δ/d makes both bound the same mean KL δ.
    kl_dims = int(np.prod(venv.action_space.shape))
    return TRPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=256,
        gamma=gamma,
        gae_lambda=lam,
        target_kl=max_kl / kl_dims,
        cg_max_steps=10,
        cg_damping=0.1,
        line_search_shrinking_factor=0.8,
        line_search_max_iter=10,
        n_critic_updates=5,
        learning_rate=1e-3,
        normalize_advantage=True,
        seed=seed,
        device="cpu",
        policy_kwargs={
            "net_arch": {"pi": list(hidden), "vf": list(hidden)},
            "activation_fn": torch.nn.Tanh,
        },
    )


def _time_sb3_iterations(model: object, iterations: int) -> list[dict[str, float]]:
    """Run `iterations` sb3 iterations, timing collection and update separately."""
    times: list[dict[str, float]] = []
    collect, train = model.collect_rollouts, model.train

    def timed_collect(*a: object, **k: object) -> object:
        t0 = time.perf_counter()
        out = collect(*a, **k)
        times.append({"collect": time.perf_counter() - t0})
        return out

    def timed_train() -> None:
        t0 = time.perf_counter()
        train()
        times[-1]["update"] = time.perf_counter() - t0

    model.collect_rollouts, model.train = timed_collect, timed_train
    model.learn(
        total_timesteps=iterations * model.n_steps * model.n_envs, reset_num_timesteps=False
    )
    model.collect_rollouts, model.train = collect, train
    return [t for t in times if "update" in t]


def bench_trpo(
    iterations: int = 5, threads: int = 1, only: str | None = None
) -> list[dict[str, object]]:
    """Seconds per iteration (N = 10 000, paper nets) of uavbs and sb3-contrib, same process;
    `only`: just the uavbs rows whose label contains it (and sb3-contrib, the ratios' base)."""
    import torch

    from uavbs.system.local_trial import LocalTrainer

    torch.set_num_threads(threads)
    rows: list[dict[str, object]] = []
    for label, extra in trpo_variants():
        if only and only not in label:
            continue
        env = extra.get("env")
        tr = LocalTrainer(paper_trial(env, **{k: v for k, v in extra.items() if k != "env"}))
        torch.set_num_threads(threads)
        tr.iterate()  # warm-up
        its = [tr.iterate() for _ in range(iterations)]
        row: dict[str, object] = {"impl": label}
        for key, col in (
            ("collect", "time_sample"),
            ("update", "time_update"),
            ("policy", "trpo_time_policy"),
            ("gradient", "trpo_time_gradient"),
            ("cg", "trpo_time_cg"),
            ("line_search", "trpo_time_line_search"),
            ("value", "trpo_time_value"),
            ("aux", "trpo_time_aux"),
            ("iteration", "time_iteration"),
        ):
            row[key] = statistics.median(r[col] for r in its)
        rows.append(row)
    model = make_sb3("uavbs/UAVBS-v0", n_envs=20, n_steps=500, seed=0)
    torch.set_num_threads(threads)
    _time_sb3_iterations(model, 1)  # warm-up
    its = _time_sb3_iterations(model, iterations)
    rows.append(
        {
            "impl": "sb3-contrib TRPO 2.9 (20 envs × 500 steps)",
            "collect": statistics.median(t["collect"] for t in its),
            "update": statistics.median(t["update"] for t in its),
            "iteration": statistics.median(t["collect"] + t["update"] for t in its),
        }
    )
    return rows


def print_trpo_table(rows: list[dict[str, object]], threads: int) -> None:
    from uavbs.learn.precision import auto_note

    sb3 = rows[-1]["iteration"]
    print(
        f"one TRPO iteration, N = 10 000, 400-300 tanh nets, torch threads = {threads} (median of repeats)"
    )
    print(auto_note())
    print(
        "| implementation | collect (s) | update (s) | of which policy step / value fit (s) "
        "| policy step: π_old and gradient / CG / line search (s) | iteration (s) | sb3 / this |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        parts = f"{r['policy']:.2f} / {r['value']:.2f}" if "policy" in r else "—"
        if r.get("aux"):
            parts += f" (+ auxiliary phase {r['aux']:.2f})"
        policy = (
            f"{r['gradient']:.2f} / {r['cg']:.2f} / {r['line_search']:.2f}" if "cg" in r else "—"
        )
        print(
            f"| {r['impl']} | {r['collect']:.2f} | {r['update']:.2f} | {parts} | {policy} "
            f"| {r['iteration']:.2f} | {sb3 / r['iteration']:.1f}× |"
        )


def learning_curves(
    env_id: str,
    seeds: int,
    iterations: int,
    n_steps: int,
    n_envs: int,
    gamma: float,
    lam: float,
    env_kwargs: dict | None = None,
    variants: dict[str, dict] | None = None,
    sb3: bool = True,
) -> list[dict[str, object]]:
    """Mean return of the episodes finished in each iteration, uavbs vs sb3-contrib, equal samples.

    `variants` maps a label to extra `trpo` settings (default: {"uavbs": {}}, the spec defaults)."""
    import torch

    from uavbs.config import TrialConfig
    from uavbs.system.local_trial import LocalTrainer

    out: list[dict[str, object]] = []
    for seed in range(seeds):
        for label, extra in (variants if variants is not None else {"uavbs": {}}).items():
            cfg = TrialConfig.model_validate(
                {
                    "seed": seed,
                    "env": env_kwargs or {},
                    "rollout": {"env_id": env_id, "num_workers": 1, "num_envs_per_worker": n_envs},
                    "trpo": {
                        "batch_size": n_steps * n_envs,
                        "gamma": gamma,
                        "gae_lambda": lam,
                        **extra,
                    },
                }
            )
            tr = LocalTrainer(cfg)
            torch.set_num_threads(1)
            for it in range(1, iterations + 1):
                row = tr.iterate()
                out.append(
                    {
                        "impl": label,
                        "seed": seed,
                        "iteration": it,
                        "env_steps": row["env_steps"],
                        "episode_return": row["episode_return"],
                    }
                )
        if not sb3:
            continue
        model = make_sb3(env_id, n_envs, n_steps, seed, gamma, lam, env_kwargs=env_kwargs)
        torch.set_num_threads(1)
        for it in range(1, iterations + 1):
            before = list(model.ep_info_buffer or [])
            model.learn(total_timesteps=n_steps * n_envs, reset_num_timesteps=False)
            rets = [e["r"] for e in _new_episodes(before, model)]
            out.append(
                {
                    "impl": "sb3-contrib",
                    "seed": seed,
                    "iteration": it,
                    "env_steps": it * n_steps * n_envs,
                    "episode_return": float(np.mean(rets)) if rets else float("nan"),
                }
            )
    return out


def _new_episodes(before: list[dict], model: object) -> list[dict]:
    """Episodes appended to sb3's 100-long info deque since `before` (matched by identity)."""
    ids = {id(e) for e in before}
    return [e for e in model.ep_info_buffer if id(e) not in ids]
