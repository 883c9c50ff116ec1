"""TRPO numerics against closed forms and brute force; the update's guarantees; a learning test."""

import numpy as np
import pytest
import torch
from helpers import bandit_batch

from uavbs.config import TrialConfig, TRPOConfig
from uavbs.learn.fisher import (
    flat_params,
)
from uavbs.learn.nets import GaussianPolicy, gaussian_kl
from uavbs.learn.trpo import TRPOLearner


@pytest.mark.slow
def test_concurrent_value_fit_gives_the_same_numbers_as_sequential():
    """The value fit in a second thread: every number as in turn at the same torch threads
    (disjoint state, own generators), at one and two, and torch's thread count left as it was."""
    threads = torch.get_num_threads()
    out = {}
    try:
        for mode, n in (("seq-1", 1), ("con-1", 1), ("seq-2", 2), ("con-2", 2)):
            torch.set_num_threads(n)
            cfg = TRPOConfig(
                hidden_sizes=(32, 32),
                fvp_fraction=0.5,
                fvp_min_states=10,
                concurrent_value_fit=mode.startswith("con"),
            )
            learner = TRPOLearner(3, 2, cfg, seed=4)
            stats = [
                learner.update(bandit_batch(learner.policy, seed=s)).as_dict() for s in range(3)
            ]
            assert torch.get_num_threads() == n
            out[mode] = (stats, flat_params(learner.policy), flat_params(learner.value))
    finally:
        torch.set_num_threads(threads)
    for n in (1, 2):
        (s_seq, p_seq, v_seq), (s_con, p_con, v_con) = out[f"seq-{n}"], out[f"con-{n}"]
        assert all(a["accepted"] for a in s_seq)
        for a, b in zip(s_seq, s_con, strict=True):
            assert {k: v for k, v in a.items() if not k.startswith("time")} == {
                k: v for k, v in b.items() if not k.startswith("time")
            }
        assert torch.equal(p_seq, p_con) and torch.equal(v_seq, v_con), n


def test_accepted_step_respects_kl_and_nan_batch_changes_nothing():
    learner = TRPOLearner(3, 2, TRPOConfig(hidden_sizes=(32, 32), max_kl=0.01))
    batch = bandit_batch(learner.policy)
    before = flat_params(learner.policy)
    with torch.no_grad():
        mu0, ls0 = learner.policy(batch.obs)
    stats = learner.update(batch)
    assert stats.accepted
    with torch.no_grad():
        mu1, ls1 = learner.policy(batch.obs)
    kl = float(gaussian_kl(mu0, ls0, mu1, ls1).mean())
    assert kl <= 0.01 + 1e-7 and kl == pytest.approx(stats.kl, rel=1e-4)
    assert stats.actual_improvement > 0
    assert not torch.equal(before, flat_params(learner.policy))

    p_before = flat_params(learner.policy).clone()
    v_before = flat_params(learner.value).clone()
    bad = bandit_batch(learner.policy, seed=1)
    bad.rewards[5] = float("nan")
    stats = learner.update(bad)
    assert not stats.accepted and stats.nonfinite
    assert stats.rejected_reason == "non-finite rewards in the batch"
    assert torch.equal(p_before, flat_params(learner.policy))
    assert torch.equal(v_before, flat_params(learner.value))


def test_non_finite_guard_fails_at_its_limit_of_consecutive_updates_only():
    from uavbs.system.local_trial import NonFiniteGuard, NonFiniteUpdateError

    def row(it, bad):
        return {"iteration": it, "trpo_nonfinite": bad, "trpo_rejected_reason": f"why {it}"}

    guard = NonFiniteGuard(3)
    for it, bad in enumerate([True, True, False, True, True], 1):  # a good update resets the count
        guard.observe(row(it, bad))
    with pytest.raises(
        NonFiniteUpdateError, match=r"iterations 4-6: 3 consecutive .*iteration 4: why 4"
    ):
        guard.observe(row(6, True))
    never = NonFiniteGuard(0)
    for it in range(1, 50):
        never.observe(row(it, True))


def test_trpo_learns_the_bandit():
    learner = TRPOLearner(3, 2, TRPOConfig(hidden_sizes=(32, 32), max_kl=0.05))
    first = float(bandit_batch(learner.policy, seed=100).rewards.mean())
    for i in range(15):
        learner.update(bandit_batch(learner.policy, seed=i))
    last = float(bandit_batch(learner.policy, seed=101).rewards.mean())
    # The start (μ ≈ 0, σ ≈ 1) scores ≈ −2.5; a clear margin, not noise (per-batch std ≈ 0.05).
    assert last > first + 0.8, (first, last)


@pytest.mark.slow
def test_learning_smoke_pendulum_via_trainer():
    from uavbs.system.local_trial import LocalTrainer

    cfg = TrialConfig.model_validate(
        {
            "seed": 0,
            "rollout": {"env_id": "Pendulum-v1", "num_workers": 1, "num_envs_per_worker": 10},
            "trpo": {"batch_size": 2000, "hidden_sizes": [64, 64], "max_kl": 0.05},
        }
    )
    trainer = LocalTrainer(cfg)
    rewards = [trainer.iterate()["reward"] for _ in range(25)]
    assert np.mean(rewards[-4:]) > np.mean(rewards[:4]) + 0.8, rewards


@pytest.mark.parametrize(
    ("fraction", "floor", "want"),
    [(0.1, 50, 200), (0.1, 500, 500), (0.1, 5000, 2000), (1.0, 5000, 2000)],
)
def test_fvp_subsample_has_its_fraction_and_floor(monkeypatch, fraction, floor, want):
    import uavbs.learn.trpo as trpo_module

    seen = []
    real = trpo_module.fisher_vector_product_analytic

    def spy(policy, obs, low=None, jacobian=None):
        seen.append(obs.shape[0])
        return real(policy, obs, low, jacobian)

    monkeypatch.setattr(trpo_module, "fisher_vector_product_analytic", spy)
    learner = TRPOLearner(
        3, 2, TRPOConfig(hidden_sizes=(16,), fvp_fraction=fraction, fvp_min_states=floor)
    )
    learner.update(bandit_batch(learner.policy, n=2000))
    assert seen == [want]


def test_orthogonal_init_has_the_baselines_gains():
    # init: orthogonal -> trunk W·Wᵀ = 2·I (gain √2), policy mean head gain 0.01, value head 1,
    # zero biases; the default keeps PyTorch's init (not orthogonal).
    from uavbs.learn.nets import ValueNet

    cfg = TRPOConfig(hidden_sizes=(16, 8), init="orthogonal", log_std="parameter")
    torch.manual_seed(0)
    policy, value = GaussianPolicy(20, 3, cfg), ValueNet(20, cfg)

    def gram(w: torch.Tensor) -> torch.Tensor:  # rows are orthonormal·gain when rows ≤ cols
        return w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w

    for net in (policy.trunk, value.trunk):
        for layer in (m for m in net if isinstance(m, torch.nn.Linear)):
            n = min(layer.weight.shape)
            torch.testing.assert_close(gram(layer.weight), 2.0 * torch.eye(n), atol=1e-5, rtol=0)
            assert torch.count_nonzero(layer.bias) == 0
    torch.testing.assert_close(gram(policy.mean.weight), 1e-4 * torch.eye(3), atol=1e-9, rtol=0)
    torch.testing.assert_close(gram(value.head.weight), torch.eye(1), atol=1e-6, rtol=0)
    default = GaussianPolicy(20, 3, TRPOConfig(hidden_sizes=(16, 8)))
    w = default.trunk[0].weight
    assert not torch.allclose(w @ w.T, (w @ w.T).diag().mean() * torch.eye(16), atol=1e-2)


@pytest.mark.parametrize("head", ["state", "parameter"])
def test_log_std_init_is_the_first_policys_log_sigma_and_refused_outside_the_clamp(head):
    from pydantic import ValidationError

    obs = torch.randn(64, 20)
    for init in (0.0, -1.2):
        cfg = TRPOConfig(hidden_sizes=(16, 8), log_std=head, log_std_init=init)
        _, log_std = GaussianPolicy(20, 3, cfg)(obs)
        # a state-dependent head adds its small random weights' share: within a few hundredths
        torch.testing.assert_close(log_std, torch.full_like(log_std, init), atol=0.1, rtol=0)
        assert abs(log_std.mean().item() - init) < 0.02
    with pytest.raises(ValidationError, match="log_std_init"):
        TRPOConfig(log_std_init=-21.0)


@pytest.mark.parametrize("native", [False, True])
def test_auto_precision_runs_exactly_the_precision_the_cpu_multiplies_natively(monkeypatch, native):
    """`auto` is bfloat16 with AMX / AVX-512 BF16 and float32 without: bit-equal to the explicit
    choice, and every stats row says which precision ran."""
    import uavbs.learn.precision as precision

    monkeypatch.setattr(precision, "native_bfloat16", lambda: native)
    want = "bfloat16" if native else "float32"
    out = {}
    for choice in ("auto", want):
        cfg = TRPOConfig(hidden_sizes=(32, 32), fvp_matmul=choice, value_matmul=choice)
        learner = TRPOLearner(3, 2, cfg, seed=5)
        stats = [learner.update(bandit_batch(learner.policy, seed=s)).as_dict() for s in range(2)]
        out[choice] = (stats, flat_params(learner.policy), flat_params(learner.value))
    (s_auto, p_auto, v_auto), (s_want, p_want, v_want) = out["auto"], out[want]
    for a, b in zip(s_auto, s_want, strict=True):
        assert a["fvp_matmul"] == a["value_matmul"] == want
        assert {k: v for k, v in a.items() if not k.startswith("time")} == {
            k: v for k, v in b.items() if not k.startswith("time")
        }
    assert torch.equal(p_auto, p_want) and torch.equal(v_auto, v_want)


def test_resolve_matmul_refuses_an_unknown_precision():
    from uavbs.learn.precision import resolve_matmul

    assert resolve_matmul("float32", native=True) == "float32"
    assert resolve_matmul("auto", native=False) == "float32"
    with pytest.raises(ValueError, match="float16"):
        resolve_matmul("float16")


def test_train_says_what_auto_precision_runs_here(monkeypatch):
    import uavbs.learn.precision as precision
    from uavbs.config import ExperimentConfig, expand_grid

    for native, want in ((False, "runs float32"), (True, "runs bfloat16")):
        monkeypatch.setattr(precision, "native_bfloat16", lambda native=native: native)
        assert want in precision.auto_note()
    assert not precision.uses_auto(TRPOConfig())
    grid = {"name": "x", "grid": {"trpo.value_matmul": ["float32", "auto"]}}
    trials = expand_grid(ExperimentConfig.model_validate(grid), "x.yaml")
    assert [precision.uses_auto(cfg.trpo) for _, cfg in trials] == [False, True]
