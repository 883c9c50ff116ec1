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


def test_value_normalization_without_preserve_keeps_the_normalised_output():
    from uavbs.learn.nets import ValueNet

    torch.manual_seed(0)
    value = ValueNet(3, TRPOConfig(hidden_sizes=(8,), value_norm_preserve=False)).double()
    obs = torch.randn(50, 3, dtype=torch.float64)
    value.update_stats(torch.randn(200, dtype=torch.float64) * 300 + 500)
    f = value.normalized(obs)
    value.update_stats(torch.randn(200, dtype=torch.float64) * 50 - 20)
    torch.testing.assert_close(value.normalized(obs), f, rtol=0, atol=0)
    torch.testing.assert_close(value(obs), value.ret_mean + value.ret_std * f)


def _explained_variance_after_a_drift(preserve: bool) -> tuple[list[float], float]:
    """Fit V on 40 batches whose returns' mean climbs by 2 per batch (≈ 2σ) for 20 batches and
    then stays; (explained variance of each batch before its fit, the head's bias at the end)."""
    from uavbs.learn.adam import FusedAdam
    from uavbs.learn.nets import ValueNet
    from uavbs.learn.value_fit import fit_value

    torch.manual_seed(0)
    cfg = TRPOConfig(hidden_sizes=(64, 64), init="orthogonal", value_norm_preserve=preserve)
    value = ValueNet(8, cfg)
    opt = FusedAdam(list(value.parameters()), lr=cfg.value_lr)
    gen, w, evs = torch.Generator().manual_seed(1), torch.randn(8), []
    for it in range(40):
        x = torch.randn(2000, 8)
        y = 2.0 * min(it, 20) + torch.tanh(x @ w) + 0.5 * torch.randn(2000)
        value.update_stats(y)
        with torch.no_grad():
            evs.append(1 - float((y - value(x)).var() / y.var()))
        fit_value(value, opt, x, y, cfg.value_epochs, cfg.value_minibatch, gen)
    return evs, float(value.head.bias.detach())


@pytest.mark.slow
def test_a_drifting_return_mean_is_tracked_sooner_when_v_moves_with_the_statistics():
    popart, popart_bias = _explained_variance_after_a_drift(preserve=True)
    art, art_bias = _explained_variance_after_a_drift(preserve=False)
    # PopArt's head bias carries the drift (−5 in normalised units) and V lags it for many
    # batches after it stops; with V moving with (μ_R, σ_R), the bias stays near 0
    assert popart_bias < -3 and abs(art_bias) < 1
    after = slice(22, 32)
    assert sum(art[after]) / 10 > sum(popart[after]) / 10 + 0.3, (art[after], popart[after])
    assert min(art[-4:]) > 0.6
