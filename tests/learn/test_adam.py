"""The value fit's Adam against torch's own fused Adam: the same numbers, the same state."""

import subprocess
import sys

import pytest
import torch

from uavbs.learn.adam import FusedAdam


def _net(seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(7, 16), torch.nn.Tanh(), torch.nn.Linear(16, 1))


def _grads(net: torch.nn.Module, step: int) -> None:
    g = torch.Generator().manual_seed(100 + step)
    for p in net.parameters():
        p.grad = torch.randn(p.shape, generator=g) * (1 + step)


def test_steps_equal_torch_fused_adam_bit_for_bit_and_states_load_both_ways():
    ours, theirs = _net(0), _net(0)
    opt = FusedAdam(list(ours.parameters()), lr=3e-3)
    ref = torch.optim.Adam(theirs.parameters(), lr=3e-3, fused=True)
    for step in range(6):
        _grads(ours, step)
        _grads(theirs, step)
        opt.step()
        ref.step()
    for a, b in zip(ours.parameters(), theirs.parameters(), strict=True):
        assert torch.equal(a, b)
    mine, torch_sd = opt.state_dict(), ref.state_dict()
    assert mine["param_groups"] == torch_sd["param_groups"]
    for i, s in torch_sd["state"].items():
        for k, v in s.items():
            assert torch.equal(mine["state"][i][k], v), (i, k)
    # a checkpoint of either continues in the other, bit for bit (and brings its lr)
    twin_theirs, twin_ours = _net(1), _net(1)
    twin_theirs.load_state_dict(ours.state_dict())
    twin_ours.load_state_dict(theirs.state_dict())
    ref2 = torch.optim.Adam(twin_theirs.parameters(), lr=1.0, fused=True)
    opt2 = FusedAdam(list(twin_ours.parameters()), lr=1.0)
    ref2.load_state_dict(mine)
    opt2.load_state_dict(torch_sd)
    assert opt2.lr == 3e-3
    for net in (twin_theirs, twin_ours):
        _grads(net, 9)
    ref2.step()
    opt2.step()
    for a, b in zip(twin_ours.parameters(), twin_theirs.parameters(), strict=True):
        assert torch.equal(a, b)


def test_a_fresh_state_has_no_entries_and_a_foreign_one_is_refused():
    opt = FusedAdam(list(_net(0).parameters()), lr=1e-3)
    assert opt.state_dict()["state"] == {}
    opt.load_state_dict(torch.optim.Adam(_net(0).parameters(), fused=True).state_dict())
    other = torch.optim.Adam(torch.nn.Linear(3, 2).parameters(), fused=True)
    with pytest.raises(ValueError, match="expected 1 group of 4 parameters"):
        opt.load_state_dict(other.state_dict())
    wrong = FusedAdam(list(torch.nn.Linear(7, 16).parameters()) * 2, lr=1e-3)  # 4, other shapes
    for p in wrong.params:
        p.grad = torch.ones_like(p)
    wrong.step()
    with pytest.raises(ValueError, match="moments of shape"):
        opt.load_state_dict(wrong.state_dict())


def test_a_learner_starts_without_importing_torch_dynamo():
    code = (
        "import sys, torch\n"
        "from uavbs.config import TRPOConfig\n"
        "from uavbs.learn.trpo import TRPOLearner\n"
        "TRPOLearner(5, 3, TRPOConfig(), 0)\n"
        "print('torch._dynamo' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
