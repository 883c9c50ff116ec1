"""`uavbs bench trial` / `grid`: what Ray costs a trial against the in-process loop, and what a
grid's parallel trials gain over running them one after another."""

from __future__ import annotations

import statistics
import time

from uavbs.tools.bench_trpo import paper_trial


def bench_trial(iterations: int = 3) -> list[dict[str, object]]:
    """Per-iteration breakdown of the paper config: in-process (no Ray) vs Ray with 1 and 2 workers."""
    import ray
    import torch

    from uavbs.system.local_trial import LocalTrainer
    from uavbs.system.ray_trial import RayTrial

    rows: list[dict[str, object]] = []

    def summarise(label: str, its: list[dict]) -> None:
        rows.append(
            {
                "mode": label,
                **{
                    k: statistics.median(r[f"time_{k}"] for r in its)
                    for k in ("sample", "update", "broadcast", "iteration")
                },
            }
        )

    for workers in (1, 2):
        cfg = paper_trial().model_copy(
            update={
                "rollout": paper_trial().rollout.model_copy(
                    update={"num_workers": workers, "num_envs_per_worker": 20 // workers}
                )
            }
        )
        local = LocalTrainer(cfg)
        torch.set_num_threads(1)
        local.iterate()
        summarise(f"in-process, {workers} sampler(s)", [local.iterate() for _ in range(iterations)])
        if not ray.is_initialized():
            ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
        trial = RayTrial(
            cfg.model_copy(update={"trpo": cfg.trpo.model_copy(update={"iterations": 10**6})})
        )
        try:
            trial.step()
            summarise(f"Ray, {workers} worker(s)", [trial.step() for _ in range(iterations)])
        finally:
            trial.shutdown()
    return rows


def print_trial_table(rows: list[dict[str, object]]) -> None:
    print("one iteration of the paper config (N = 10 000), seconds, median of repeats")
    print("| mode | sample | update | broadcast | iteration | vs in-process |")
    print("|---|---:|---:|---:|---:|---:|")
    base: dict[str, float] = {}
    for r in rows:
        n = r["mode"].split(", ")[1].split()[0]
        if r["mode"].startswith("in-process"):
            base[n] = float(r["iteration"])
        ratio = float(r["iteration"]) / base[n] - 1.0
        print(
            f"| {r['mode']} | {r['sample']:.3f} | {r['update']:.3f} | {r['broadcast']:.4f} | "
            f"{r['iteration']:.3f} | {ratio:+.1%} |"
        )


def bench_grid(iterations: int = 8) -> dict[str, float]:
    """Wall time of a 2-trial grid run in parallel on Tune vs the same trials one after another."""
    import tempfile

    from uavbs.config import ExperimentConfig
    from uavbs.system.experiment import run_experiment

    base = {
        "trpo": {"iterations": iterations, "batch_size": 10000, "fvp_fraction": 0.2},
        "rollout": {"num_envs_per_worker": 20},
        "evaluation": {"eval_every": 0, "episodes": 1},
        "checkpoint": {"checkpoint_every": iterations},
        "grid": {"env.radio": ["high-rise", "suburban"]},
    }
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as storage:
        for label, concurrent in (("parallel", 0), ("sequential", 1)):
            exp = ExperimentConfig.model_validate(
                {"name": f"bench-{label}", "max_concurrent_trials": concurrent, **base}
            )
            t0 = time.perf_counter()
            run_experiment(exp, "bench", storage)
            out[label] = time.perf_counter() - t0
    out["ratio"] = out["parallel"] / out["sequential"]
    return out
