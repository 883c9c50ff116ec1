"""The recurrent policy: its replay over stored states, its gradient and its Fisher-vector product."""

import math

import numpy as np
import pytest
import torch

from uavbs.config import TrialConfig, TRPOConfig
from uavbs.learn.batch import Batch
from uavbs.learn.fisher import fisher_vector_product_double_backprop, flat_params, set_flat_params
from uavbs.learn.nets import gaussian_kl, gaussian_log_prob, make_policy
from uavbs.learn.sequences import make_sequences, replay_outputs
from uavbs.system import schema
from uavbs.system.local_trial import LocalTrainer
from uavbs.system.sampler import Sampler

GRU = {"policy": "gru", "fvp": "double_backprop", "recurrent_size": 6, "hidden_sizes": [8]}
HISTOGRAM = {"histogram_cells": 3, "histogram_basis": 3}  # 9 cells (ignored by the others)


CELLS = ["gru", "lstm", "histogram"]


def _sampler(max_steps=7, num_envs=3, seed=0, cell="gru"):
    cfg = TrialConfig.model_validate(
        {
            "env": {"max_steps": max_steps, "observe_odometry": True},
            "rollout": {"num_envs_per_worker": num_envs},
            "trpo": {**GRU, **HISTOGRAM, "policy": cell, "batch_size": 30, "value_minibatch": 10},
        }
    )
    return Sampler.for_worker(cfg, 0), cfg


def _batch(sampler, calls=(9, 8)):
    return schema.to_batch([sampler.sample(k) for k in calls])


def _step_by_step(policy, batch):
    """(μ, log σ) of every row by stepping each env from a zero state at its first row and at every
    row after an episode end: the brute force the replay must equal when it starts from zeros."""
    mean, log_std = torch.empty_like(batch.actions), torch.empty_like(batch.actions)
    for e in batch.env_ids.unique():
        h = policy.initial_state(1).to(batch.obs.dtype)
        for i in torch.nonzero(batch.env_ids == e).squeeze(1):
            mu, ls, h = policy.step(batch.obs[i : i + 1], h)
            mean[i], log_std[i] = mu[0], ls[0]
            if batch.terminated[i] or batch.truncated[i]:
                h = torch.zeros_like(h)
    return mean, log_std


@pytest.mark.parametrize("cell", CELLS)
def test_the_state_restarts_at_every_episode_start_and_is_stored_per_row(cell):
    s, _ = _sampler(cell=cell)
    batch = _batch(s, (9,))
    state = batch.policy_state.reshape(9, 3, -1)
    # an LSTM's state is (h, c); a histogram's, the evidence of its 9 cells and the 15 inputs
    assert state.shape[-1] == {"gru": 6, "lstm": 12, "histogram": 9 + 15}[cell]
    assert torch.all(state[0] == 0)  # the reset
    ended = (batch.terminated | batch.truncated).reshape(9, 3)
    assert ended.any() and not ended.all()  # staggered episodes end inside the rows
    fresh = torch.zeros(9, 3, dtype=torch.bool)
    fresh[0], fresh[1:] = True, ended[:-1]
    assert torch.all(state[fresh] == 0) and torch.all(state[~fresh].abs().sum(-1) > 0)


@pytest.mark.parametrize("cell", CELLS)
@pytest.mark.parametrize("length", [0, 1, 4, 100])
def test_replay_from_the_stored_states_reproduces_the_samplers_log_probs(length, cell):
    s, _ = _sampler(cell=cell)
    _batch(s, (5,))  # the next batch starts mid-episode, from a carried state
    batch = _batch(s)
    seq = make_sequences(batch, length)
    policy = s.policy
    mean, log_std = replay_outputs(policy, seq)
    torch.testing.assert_close(
        gaussian_log_prob(mean, log_std, batch.actions), batch.log_probs, rtol=0, atol=2e-5
    )
    if length:
        assert seq.obs.shape[0] == length


@pytest.mark.parametrize("cell", CELLS)
def test_whole_rows_replay_equals_stepping_every_env_at_other_weights(cell):
    s, _ = _sampler(cell=cell)
    batch = _batch(s)  # from the reset: the first states are zeros
    policy = s.policy
    torch.manual_seed(1)
    set_flat_params(policy, flat_params(policy) + 0.3 * torch.randn_like(flat_params(policy)))
    want = _step_by_step(policy, batch)
    got = replay_outputs(policy, make_sequences(batch, 0))
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)


def _double_batch(seed=0, envs=3, steps=6, obs_dim=3, state_size=4):
    """A synthetic batch in float64 with episode ends inside the rows and stored states."""
    g = torch.Generator().manual_seed(seed)
    n = envs * steps
    ended = torch.zeros(steps, envs, dtype=torch.bool)
    ended[2, 0] = ended[3, 1] = True
    state = 0.5 * torch.randn(steps, envs, state_size, generator=g, dtype=torch.float64)
    state[3, 0] = state[4, 1] = 0.0  # after an end
    return Batch(
        obs=torch.randn(n, obs_dim, generator=g, dtype=torch.float64),
        actions=torch.randn(n, 2, generator=g, dtype=torch.float64),
        log_probs=torch.zeros(n, dtype=torch.float64),
        rewards=torch.zeros(n, dtype=torch.float64),
        terminated=torch.zeros(n, dtype=torch.bool),
        truncated=ended.reshape(-1),
        cut=torch.zeros(n, dtype=torch.bool),
        next_obs=torch.zeros(n, obs_dim, dtype=torch.float64),
        env_ids=torch.arange(envs).repeat(steps),
        policy_state=state.reshape(n, state_size),
    )


def _tiny_gru(cell="gru"):
    """A recurrent policy in float64 with its synthetic batch: of 3 inputs and state size 4 (an
    LSTM's h and c of 2 each), or a histogram's of 2 RSS and 5 odometry inputs over 4 cells."""
    torch.manual_seed(0)
    size = {"gru": 4, "lstm": 2, "histogram": 1}[cell]
    cfg = TRPOConfig(
        policy=cell,
        fvp="double_backprop",
        recurrent_size=size,
        hidden_sizes=(5,),
        histogram_cells=2,
        histogram_basis=3,
    )
    obs_dim, state_size = (7, 4 + 7) if cell == "histogram" else (3, 4)
    policy = make_policy(obs_dim, 2, cfg).double()
    assert policy.state_size == state_size
    for p in policy.parameters():  # spread the heads so that σ varies with the state
        torch.nn.init.normal_(p, std=0.5)
    return policy, _double_batch(obs_dim=obs_dim, state_size=state_size)


def _as_function(policy, seq, of):
    """θ ↦ of(μ(θ), log σ(θ)) of the replay, for torch.autograd.functional."""
    names = [k for k, _ in policy.named_parameters()]
    shapes = [p.shape for p in policy.parameters()]

    class Replay(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.policy = policy

        def forward(self):
            return replay_outputs(self.policy, seq)

    module = Replay()

    def f(theta):
        ps, i = {}, 0
        for k, s in zip(names, shapes, strict=True):
            ps[f"policy.{k}"] = theta[i : i + math.prod(s)].view(s)
            i += math.prod(s)
        return of(*torch.func.functional_call(module, ps, ()))

    return f


@pytest.mark.parametrize("cell", CELLS)
@pytest.mark.parametrize("length", [0, 2])
def test_the_fvp_through_the_gru_equals_the_kl_hessian(length, cell):
    policy, batch = _tiny_gru(cell)
    seq = make_sequences(batch, length)
    with torch.no_grad():
        mu0, ls0 = replay_outputs(policy, seq)
    hess = torch.autograd.functional.hessian(
        _as_function(policy, seq, lambda mu, ls: gaussian_kl(mu0, ls0, mu, ls).mean()),
        flat_params(policy),
    )
    fvp = fisher_vector_product_double_backprop(policy, None, lambda: replay_outputs(policy, seq))
    for k in range(3):
        v = torch.randn(
            hess.shape[0], dtype=torch.float64, generator=torch.Generator().manual_seed(k)
        )
        torch.testing.assert_close(fvp(v), hess @ v, rtol=1e-8, atol=1e-10)
    assert torch.linalg.eigvalsh(hess).min() > -1e-10  # a Fisher: positive semi-definite


@pytest.mark.parametrize("cell", CELLS)
def test_the_surrogate_gradient_through_time_equals_finite_differences(cell):
    policy, batch = _tiny_gru(cell)
    seq = make_sequences(batch, 0)
    adv = torch.randn(batch.rewards.shape, dtype=torch.float64)

    def surrogate(mu, ls):
        return (torch.exp(gaussian_log_prob(mu, ls, batch.actions)) * adv).mean()

    f = _as_function(policy, seq, surrogate)
    theta = flat_params(policy)
    t = theta.clone().requires_grad_()
    (g,) = torch.autograd.grad(f(t), t)
    eps = 1e-6
    for i in range(0, theta.numel(), max(1, theta.numel() // 25)):
        e = torch.zeros_like(theta)
        e[i] = eps
        fd = (f(theta + e) - f(theta - e)) / (2 * eps)
        assert abs(float(fd - g[i])) < 1e-7, i
    # the learner's path (the module's parameters, as in TRPOLearner) gives the same gradient
    mu, ls = replay_outputs(policy, seq)
    got = torch.cat(
        [x.reshape(-1) for x in torch.autograd.grad(surrogate(mu, ls), list(policy.parameters()))]
    )
    torch.testing.assert_close(got, g, rtol=1e-10, atol=1e-12)


def test_a_recurrent_trial_updates_within_the_trust_region_and_resumes_its_state():
    cfg = TrialConfig.model_validate(
        {
            "env": {"max_steps": 12, "observe_odometry": True, "cluster_center": "random"},
            "rollout": {"num_workers": 2, "num_envs_per_worker": 3},
            "trpo": {
                **GRU,
                "batch_size": 60,
                "value_minibatch": 20,
                "bptt_length": 4,
                "fvp_fraction": 0.5,
                "fvp_min_states": 10,
            },
        }
    )
    torch.set_num_threads(1)
    trainer = LocalTrainer(cfg)
    rows = [trainer.iterate() for _ in range(3)]
    assert all(r["trpo_accepted"] for r in rows)
    assert all(0 < r["trpo_kl"] <= cfg.trpo.max_kl for r in rows)
    # the sampler's state is part of its state dict: a restored sampler continues the same rows
    a = trainer.samplers[0]
    b = Sampler.for_worker(cfg, 0)
    b.load_state_dict(a.state_dict())
    b.policy.load_state_dict(a.policy.state_dict())
    ra, rb = a.sample(5), b.sample(5)
    for name in (schema.ACTION, schema.POLICY_STATE, schema.LOG_PROB):
        assert ra.column(name).equals(rb.column(name)), name


def test_a_recurrent_policy_needs_the_double_backprop_fvp():
    with pytest.raises(ValueError, match="fvp: double_backprop"):
        TRPOConfig(policy="gru")
    with pytest.raises(TypeError, match="step"):
        _tiny_gru()[0](torch.zeros(1, 3, dtype=torch.float64))


class _CueEnv:
    """A memory task: slot 0 shows a cue c = ±1, later slots show 0; every later slot pays
    −(a₀ − c)². Without memory the best is a₀ = 0 (−1 per slot); with it, 0."""

    def __new__(cls, steps: int = 4):
        import gymnasium as gym

        class Cue(gym.Env):
            observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
            action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

            def reset(self, *, seed=None, options=None):
                super().reset(seed=seed)
                self.t, self.cue = 0, float(self.np_random.choice([-1.0, 1.0]))
                return np.array([self.cue], np.float32), {}

            def step(self, action):
                self.t += 1
                reward = -((float(action[0]) - self.cue) ** 2) if self.t > 1 else 0.0
                return np.zeros(1, np.float32), reward, False, self.t >= steps, {}

        return Cue()


@pytest.mark.slow
def test_a_gru_policy_learns_a_memory_task_that_a_feed_forward_one_cannot():
    import gymnasium as gym

    gym.register("uavbs-test/Cue-v0", entry_point=_CueEnv)
    torch.set_num_threads(1)
    returns = {}
    memory = {**GRU, "recurrent_size": 8, "bptt_length": 0}
    for policy, extra in (("mlp", {}), ("gru", memory), ("lstm", {**memory, "policy": "lstm"})):
        cfg = TrialConfig.model_validate(
            {
                "seed": 0,
                "rollout": {"env_id": "uavbs-test/Cue-v0", "num_envs_per_worker": 50},
                "trpo": {
                    "hidden_sizes": [16],
                    "batch_size": 1000,
                    "value_minibatch": 100,
                    "max_kl": 0.05,
                    **extra,
                },
            }
        )
        trainer = LocalTrainer(cfg)
        rows = [trainer.iterate() for _ in range(25)]
        returns[policy] = float(np.mean([r["episode_return"] for r in rows[-3:]]))
    assert returns["mlp"] < -2.5  # ≈ −3: three slots at −1 (the cue is a coin flip to it)
    assert returns["gru"] > -1.0 and returns["lstm"] > -1.0, returns  # they remember the cue


def test_the_line_search_kl_of_a_recurrent_update_is_the_kl_of_the_policies_stepped_through():
    import copy

    cfg = TrialConfig.model_validate(
        {
            "env": {"max_steps": 9, "observe_odometry": True},
            "rollout": {"num_envs_per_worker": 4},
            "trpo": {**GRU, "batch_size": 60, "value_minibatch": 20, "bptt_length": 0},
        }
    )
    trainer = LocalTrainer(cfg)
    sampler, learner = trainer.samplers[0], trainer.learner
    batch = schema.to_batch([sampler.sample(15)])  # from the reset: zero states at the first rows
    old = copy.deepcopy(learner.policy)
    stats = learner.update(batch)
    assert stats.accepted
    with torch.no_grad():
        mu0, ls0 = _step_by_step(old, batch)
        mu1, ls1 = _step_by_step(learner.policy, batch)
    torch.testing.assert_close(
        float(gaussian_kl(mu0, ls0, mu1, ls1).mean()), stats.kl, rtol=1e-4, atol=1e-7
    )
