"""The learned histogram filter: its interpolation and its posterior against brute force."""

import numpy as np
import pytest
import torch

from uavbs.config import TrialConfig
from uavbs.learn.auxiliary import posterior_nll
from uavbs.learn.histogram import ODOMETRY, REACH, HistogramCell, interpolate


def test_interpolate_is_numpys_piecewise_linear_interpolation_constant_beyond_the_last_knot():
    g = torch.Generator().manual_seed(0)
    values = torch.randn(4, 7, generator=g, dtype=torch.float64)
    r = 3.5 * torch.rand(4, 11, generator=g, dtype=torch.float64)  # beyond the last knot too
    r[:, 0], r[:, 1] = 0.0, 3.0  # a knot's distance, exactly
    got = interpolate(values, r, 0.5)
    knots = 0.5 * np.arange(7)
    for b in range(4):
        want = np.interp(r[b].numpy(), knots, values[b].numpy())  # clamps at the ends
        np.testing.assert_allclose(got[b].numpy(), want, rtol=0, atol=1e-12)


def _cell(cells=5, basis=6, rss=3, mode=False):
    torch.manual_seed(0)
    cell = HistogramCell(rss + ODOMETRY, cells, basis, (8,), mode).double()
    for p in cell.parameters():  # a likelihood and a prior far from flat
        torch.nn.init.normal_(p, std=0.7)
    return cell


@pytest.mark.parametrize("mode", [False, True])
def test_the_posterior_after_some_slots_is_bayes_rule_on_the_grid_computed_cell_by_cell(mode):
    cell, slots, envs = _cell(mode=mode), 6, 2
    g = torch.Generator().manual_seed(1)
    x = torch.randn(slots, envs, cell.input_dim, generator=g, dtype=torch.float64)
    x[..., -ODOMETRY : -ODOMETRY + 2] *= 0.8  # displacements inside the grid
    state = torch.zeros(envs, cell.state_size, dtype=torch.float64)
    for t in range(slots):
        state = cell(x[t], state)
    got = cell.summary(state)
    knots = np.linspace(0.0, REACH, 6)
    grid, prior = cell.grid.numpy(), cell.prior.detach().numpy()
    with torch.no_grad():
        a = cell.likelihood(torch.cat([x[..., :3], x[..., -3:-2]], -1)).numpy()  # [T, B, J]
    for b in range(envs):
        log_post = prior.copy()
        for k, cell_offset in enumerate(grid):
            for t in range(slots):
                p = x[t, b, -ODOMETRY : -ODOMETRY + 2].numpy()
                log_post[k] += np.interp(np.linalg.norm(cell_offset - p), knots, a[t, b])
        w = np.exp(log_post - log_post.max())
        w /= w.sum()
        p = x[-1, b, -ODOMETRY : -ODOMETRY + 2].numpy()
        mean = w @ grid
        spread = np.sqrt((w @ grid**2 - mean**2).sum())
        rng = w @ np.linalg.norm(grid - p, axis=1)
        want = np.r_[mean - p, spread, rng]
        if mode:  # the most likely cell relative to the UAV, and the heading to it
            d = grid[np.argmax(log_post)] - p
            half_cell = (grid[1, 0] - grid[0, 0]) / 2
            want = np.r_[want, d, d / max(np.linalg.norm(d), half_cell)]
        want = np.r_[want, x[-1, b].numpy()]
        np.testing.assert_allclose(got[b].detach().numpy(), want, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("mode", [False, True])
def test_a_replayed_chunk_with_a_restart_equals_stepping_it(mode):
    cell, slots, envs = _cell(mode=mode), 7, 3
    g = torch.Generator().manual_seed(2)
    x = torch.randn(slots, envs, cell.input_dim, generator=g, dtype=torch.float64)
    keep = torch.ones(slots, envs, dtype=torch.float64)
    keep[3, 0] = keep[0, 1] = keep[5, 1] = 0.0  # episode starts inside the chunk
    entry = cell(x[0], torch.zeros(envs, cell.state_size, dtype=torch.float64))  # a carried state
    state, want = entry, []
    for t in range(slots):
        state = cell(x[t], state * keep[t].unsqueeze(-1))
        want.append(cell.summary(state))
    torch.testing.assert_close(
        cell.replay(x, entry, keep), torch.stack(want), rtol=1e-9, atol=1e-10
    )


def test_an_offsets_cell_weights_are_bilinear_over_the_four_nearest_centres_clamped_to_the_grid():
    cell = _cell(cells=4)  # centres at ±0.5 and ±1.5 (L) per axis
    offsets = torch.tensor(
        [[0.0, 0.0], [-0.5, 1.5], [0.25, -1.0], [7.0, -9.0]], dtype=torch.float64
    )
    w = cell.cell_weights(offsets)
    torch.testing.assert_close(w.sum(-1), torch.ones(4, dtype=torch.float64))
    assert (w >= 0).all() and ((w > 0).sum(-1) <= 4).all()
    inside = offsets[:3]
    torch.testing.assert_close(w[:3] @ cell.grid.double(), inside)  # bilinear: the mean is exact
    brute = [min(range(16), key=lambda k: float((cell.grid[k] - o).norm())) for o in offsets]
    assert w[1].argmax() == brute[1] and w[1].max() == 1.0  # on a centre: that cell alone
    assert w[3].max() == 1.0 and w[3].argmax() == brute[3]  # outside: the nearest corner


def test_the_posteriors_cross_entropy_is_the_negative_log_probability_of_a_one_cell_target():
    g = torch.Generator().manual_seed(3)
    logits = torch.randn(5, 9, generator=g, dtype=torch.float64)
    log_w = torch.log_softmax(logits, -1)
    cells = torch.zeros(5, 9, dtype=torch.float64)
    cells[torch.arange(5), torch.tensor([0, 3, 8, 2, 2])] = 1.0
    mask = torch.tensor([True, True, False, True, True])
    want = -np.mean([float(log_w[i, k]) for i, k in ((0, 0), (1, 3), (3, 2), (4, 2))])
    assert float(posterior_nll(log_w, cells, mask)) == pytest.approx(want, rel=1e-12)
    sure = logits.clone()  # its gradient in the logits is w − t, also where w is sure
    sure[0, 5] = 40.0
    x = sure.requires_grad_(True)
    posterior_nll(torch.log_softmax(x, -1), cells, mask).backward()
    torch.testing.assert_close(x.grad[0], (torch.softmax(sure[0], -1) - cells[0]).detach() / 4)


def test_a_histogram_policy_needs_the_odometry_of_the_uavbs_env():
    trpo = {"policy": "histogram", "fvp": "double_backprop"}
    with pytest.raises(ValueError, match=r"env\.observe_odometry"):
        TrialConfig.model_validate({"trpo": trpo})
    with pytest.raises(ValueError, match=r"env\.history 1"):
        TrialConfig.model_validate({"env": {"observe_odometry": True, "history": 4}, "trpo": trpo})
    TrialConfig.model_validate({"env": {"observe_odometry": True}, "trpo": trpo})
    gru = {"policy": "gru", "fvp": "double_backprop", "histogram_mode": True}
    with pytest.raises(ValueError, match=r"histogram_mode: policy gru has no posterior"):
        TrialConfig.model_validate({"env": {"observe_odometry": True}, "trpo": gru})


def test_the_heading_to_the_mode_is_a_unit_vector_until_within_half_a_cell():
    cell = HistogramCell(1 + ODOMETRY, 4, 3, (4,), mode=True).double()  # cells 1 L wide
    evidence = torch.full((3, 16), -50.0, dtype=torch.float64)
    evidence[:, 10] = 0.0  # the cell centred at (0.5, 0.5)
    x = torch.zeros(3, cell.input_dim, dtype=torch.float64)
    x[:, -ODOMETRY : -ODOMETRY + 2] = torch.tensor([[-1.5, 0.5], [0.2, 0.5], [0.5, 0.5]])
    summary = cell.posterior_summary(evidence, x, cell.distances(x))
    torch.testing.assert_close(
        summary[:, 4:6], torch.tensor([[2.0, 0.0], [0.3, 0.0], [0.0, 0.0]]).double()
    )
    torch.testing.assert_close(
        summary[:, 6:8], torch.tensor([[1.0, 0.0], [0.6, 0.0], [0.0, 0.0]]).double()
    )
