"""The value fit: hand-written gradients, PopArt rescaling, bfloat16."""

import pytest
import torch

from uavbs.config import TRPOConfig


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_hand_written_value_gradients_equal_autograd(activation):
    from uavbs.learn.nets import ValueNet
    from uavbs.learn.value_fit import mlp_regression_grads

    torch.manual_seed(1)
    value = ValueNet(5, TRPOConfig(hidden_sizes=(16, 12), activation=activation)).double()
    x, y = torch.randn(40, 5, dtype=torch.float64), torch.randn(40, dtype=torch.float64)
    loss = ((value.normalized(x) - y) ** 2).mean()
    want = torch.autograd.grad(loss, list(value.parameters()))
    linears = [m for m in value.trunk if isinstance(m, torch.nn.Linear)] + [value.head]
    got_loss = mlp_regression_grads(linears, activation == "tanh", x, y)
    assert float(got_loss) == pytest.approx(float(loss.detach()), rel=1e-12)
    for p, w in zip(value.parameters(), want, strict=True):
        torch.testing.assert_close(p.grad, w, rtol=1e-10, atol=1e-12)


def test_bfloat16_value_gradients_are_close_to_float32():
    from uavbs.learn.nets import ValueNet
    from uavbs.learn.value_fit import mlp_regression_grads

    torch.manual_seed(2)
    value = ValueNet(10, TRPOConfig())  # the paper's 400-300 net: its middle layer runs low
    x, y = torch.randn(256, 10), torch.randn(256)
    linears = [m for m in value.trunk if isinstance(m, torch.nn.Linear)] + [value.head]
    mlp_regression_grads(linears, True, x, y)
    exact = [p.grad.clone() for p in value.parameters()]
    mlp_regression_grads(linears, True, x, y, torch.bfloat16)
    for p, e in zip(value.parameters(), exact, strict=True):
        assert float((p.grad - e).norm() / e.norm()) < 2e-2


def test_value_normalization_rescale_keeps_v_exactly():
    from uavbs.learn.nets import ValueNet

    torch.manual_seed(0)
    value = ValueNet(3, TRPOConfig(hidden_sizes=(8,))).double()
    obs = torch.randn(50, 3, dtype=torch.float64)
    value.update_stats(torch.randn(200, dtype=torch.float64) * 300 + 500)  # first batch: set
    before = value(obs)
    value.update_stats(torch.randn(200, dtype=torch.float64) * 50 - 20)  # moves μ_R and σ_R
    torch.testing.assert_close(value(obs), before, rtol=1e-12, atol=1e-9)
    assert value.ret_mean != 0 and value.ret_std != 1
