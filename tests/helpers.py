"""Shared test helpers (on the path by `pythonpath` in pyproject.toml)."""


def tiny_experiment(
    name: str,
    iterations: int,
    eval_every: int = 2,
    grid: str = "  env.radio: [high-rise, suburban]\n",
) -> str:
    """A grid small enough for CI: 20-slot episodes, 16-16 nets, 80 samples per iteration."""
    return (
        f"name: {name}\nenv:\n  max_steps: 20\n"
        f"trpo:\n  iterations: {iterations}\n  batch_size: 80\n  hidden_sizes: [16, 16]\n  value_minibatch: 40\n"
        "rollout:\n  num_envs_per_worker: 8\n"
        f"evaluation:\n  eval_every: {eval_every}\n  episodes: 1\n"
        "checkpoint:\n  checkpoint_every: 2\n"
        f"grid:\n{grid}"
    )
