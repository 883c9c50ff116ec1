"""Conjugate gradient, the step length and the line search."""

import pytest
import torch
from helpers import bandit_batch

from uavbs.config import TRPOConfig
from uavbs.learn.fisher import (
    flat_params,
)
from uavbs.learn.trpo import TRPOLearner
from uavbs.learn.trust_region import conjugate_gradient, trust_region_step


def test_conjugate_gradient_solves_spd_system():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(30, 30, generator=g, dtype=torch.float64)
    spd = a @ a.T + 0.5 * torch.eye(30, dtype=torch.float64)
    b = torch.randn(30, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: spd @ v, b, iters=200, damping=0.0, residual_tol=1e-20)
    torch.testing.assert_close(spd @ x, b, rtol=1e-8, atol=1e-8)
    # damping solves (A + dI) x = b
    x = conjugate_gradient(lambda v: spd @ v, b, iters=200, damping=0.3, residual_tol=1e-20)
    torch.testing.assert_close(spd @ x + 0.3 * x, b, rtol=1e-8, atol=1e-8)


def test_trust_region_step_has_quadratic_kl_delta_and_rejects_bad_curvature():
    x = torch.tensor([1.0, 2.0])
    f = torch.tensor([[2.0, 0.0], [0.0, 1.0]])
    step = trust_region_step(x, f @ x, 0.02)
    assert float(0.5 * step @ f @ step) == pytest.approx(0.02)
    assert trust_region_step(x, -(f @ x), 0.02) is None
    assert trust_region_step(x, torch.tensor([float("nan"), 0.0]), 0.02) is None


def test_failed_line_search_restores_parameters_exactly():
    learner = TRPOLearner(3, 2, TRPOConfig(hidden_sizes=(16,), max_kl=1e-12, backtrack_iters=2))
    before = flat_params(learner.policy).clone()
    stats = learner.update(bandit_batch(learner.policy))
    assert not stats.accepted and stats.line_search_steps == 2
    assert torch.equal(before, flat_params(learner.policy))
