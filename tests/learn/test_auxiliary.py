"""The auxiliary phase of a recurrent policy: its labels, its loss, that it teaches the GRU and
keeps the policy, and that a learner carries its state."""

import numpy as np
import pytest
import torch

from uavbs.config import ConfigError, EnvConfig, TrialConfig, TRPOConfig, load_experiment
from uavbs.learn.auxiliary import AuxiliaryPhase, cluster_offset, label_variance, masked_mse
from uavbs.learn.nets import GRUGaussianPolicy
from uavbs.learn.sequences import Sequences
from uavbs.learn.trpo import TRPOLearner
from uavbs.sim.env import UAVBSVectorEnv, privileged_columns
from uavbs.system import schema
from uavbs.system.local_trial import LocalTrainer

GRU = {"policy": "gru", "fvp": "double_backprop", "recurrent_size": 6, "hidden_sizes": [8]}
PRIVILEGED = {"critic_position": True, "critic_center": True, "cluster_center": "random"}


@pytest.mark.parametrize("observe_position", [False, True])
def test_the_labels_are_the_centre_minus_the_uav_over_the_half_width(observe_position):
    seen = {"observe_position": observe_position, "critic_position": not observe_position}
    cfg = EnvConfig(**{**PRIVILEGED, **seen, "observe_odometry": True})
    env = UAVBSVectorEnv(4, config=cfg)
    obs, _ = env.reset(seed=3)
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
    got = cluster_offset(torch.as_tensor(obs), *privileged_columns(cfg))
    want = (env.state.center - env.state.uav[:, :2]) / cfg.area_half_width
    np.testing.assert_allclose(got[:, :2].numpy(), want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got[:, 2].numpy(), np.hypot(*want.T), rtol=1e-5, atol=1e-6)


def test_masked_mse_is_the_mean_squared_norm_over_the_kept_slots():
    g = torch.Generator().manual_seed(0)
    pred, target = torch.randn(7, 2, generator=g), torch.randn(7, 2, generator=g)
    mask = torch.tensor([True, False, True, True, False, False, True])
    brute = sum(float(((pred[i] - target[i]) ** 2).sum()) for i in range(7) if mask[i]) / 4
    assert float(masked_mse(pred, target, mask)) == pytest.approx(brute, rel=1e-6)


def test_the_label_variance_is_the_mse_of_the_batch_mean():
    g = np.random.default_rng(0)
    y = g.normal(size=(9, 3)) * [1.0, 2.0, 0.5] + [3.0, -1.0, 0.0]
    brute = np.mean([np.sum((row - y.mean(0)) ** 2) for row in y])
    assert label_variance(torch.tensor(y)) == pytest.approx(brute, rel=1e-9)
    assert label_variance(torch.tensor(np.tile(y[:1], (5, 1)))) == 0.0  # one label: nothing to know


def _cue_sequences(length=6, chunks=40, seed=0):
    """Chunks whose first slot shows a cue c = ±1 and later slots 0; the label of every slot is
    (c, −c, c), so the GRU must hold the cue to predict it. The last chunk is padded after slot 2."""
    g = torch.Generator().manual_seed(seed)
    cue = torch.randint(0, 2, (chunks,), generator=g).float() * 2 - 1
    obs = torch.zeros(length, chunks, 3)
    obs[0, :, 0] = cue
    index = torch.arange(length * chunks).view(length, chunks)
    index[3:, -1] = -1
    keep = torch.ones(length, chunks)
    keep[0] = 0
    seq = Sequences(obs, torch.zeros(chunks, 6), keep, index, torch.nonzero(index.reshape(-1) >= 0))
    labels = torch.zeros(length * chunks, 3)
    labels.view(length, chunks, 3)[:, :, 0] = cue
    labels.view(length, chunks, 3)[:, :, 1] = -cue
    labels.view(length, chunks, 3)[:, :, 2] = cue
    return seq, labels


def _policy(seed=0):
    """A GRU policy whose mean depends on its state (a fresh one's head is near zero)."""
    torch.manual_seed(seed)
    policy = GRUGaussianPolicy(3, 2, TRPOConfig(**GRU))
    torch.nn.init.normal_(policy.mean.weight, std=1.0)
    return policy


def test_the_auxiliary_phase_teaches_the_gru_what_it_must_remember_and_keeps_the_policy():
    seq, labels = _cue_sequences()
    kls = {}
    for beta in (0.0, 100.0):
        policy = _policy()
        aux = AuxiliaryPhase(
            policy, epochs=4, lr=3e-2, clone_weight=beta, minibatch_chunks=10, seed=1
        )
        runs = [aux.run(seq, labels) for _ in range(6)]
        first, last = runs[0], runs[-1]
        assert first.loss_before > 1.5  # ≈ 3: the head starts near 0, the labels are ±1 per column
        assert first.label_var == pytest.approx(label_variance(labels), rel=1e-6)
        assert last.loss_after < 0.1 * first.label_var  # far better than the mean label
        assert last.loss_after < 0.1 * first.loss_before, [r.loss_after for r in runs]
        kls[beta] = max(r.kl for r in runs)
    assert kls[100.0] < 0.2 * kls[0.0], kls  # the penalty keeps the policy's outputs


def test_a_phase_that_clones_the_policy_keeps_its_actions_closer_by_moving_its_trunk():
    seq, labels = _cue_sequences()
    kls, trunk_moved = {}, {}
    for clones in (False, True):
        policy = _policy()
        trunk = [p.detach().clone() for p in policy.trunk.parameters()]
        aux = AuxiliaryPhase(
            policy, 4, 3e-2, clone_weight=1.0, minibatch_chunks=10, seed=1, clones_policy=clones
        )
        runs = [aux.run(seq, labels) for _ in range(6)]
        assert runs[-1].loss_after < 0.1 * runs[0].label_var  # it still learns the labels
        kls[clones] = sum(r.kl for r in runs)
        trunk_moved[clones] = any(
            not torch.equal(a, b) for a, b in zip(trunk, policy.trunk.parameters(), strict=True)
        )
    assert trunk_moved == {False: False, True: True}
    assert kls[True] < 0.5 * kls[False], kls


def _aux_sections(**trpo):
    return {
        "env": {"max_steps": 12, "observe_odometry": True, **PRIVILEGED},
        "rollout": {"num_envs_per_worker": 3},
        "trpo": {
            **GRU,
            "batch_size": 36,
            "value_minibatch": 12,
            "bptt_length": 4,
            "fvp_min_states": 10,
            "aux_epochs": 2,
            "aux_minibatch_chunks": 3,
            **trpo,
        },
    }


def _aux_config(**trpo):
    return TrialConfig.model_validate(_aux_sections(**trpo))


def test_a_trial_runs_the_auxiliary_phase_and_a_restored_learner_continues_it_exactly():
    torch.set_num_threads(1)
    cfg = _aux_config()
    trainer = LocalTrainer(cfg)
    rows = [trainer.iterate() for _ in range(2)]
    for r in rows:
        assert r["trpo_accepted"] and r["trpo_aux_loss_before"] > 0 and r["trpo_time_aux"] > 0
        assert r["trpo_aux_label_var"] > 0  # the labels vary over the batch's states
        assert np.isfinite(r["trpo_aux_kl"]) and r["trpo_aux_kl"] >= 0
    learner = trainer.learner
    twin = TRPOLearner(
        trainer.samplers[0].obs_dim,
        trainer.samplers[0].act_dim,
        cfg.trpo,
        99,
        trainer.samplers[0].policy_dim,
        learner.aux_columns,
    )
    twin.load_state_dict(learner.state_dict())
    batch = trainer.samplers[0].sample(12)
    a, b = learner.update(schema.to_batch([batch])), twin.update(schema.to_batch([batch]))
    assert a.aux_loss_after == b.aux_loss_after and a.aux_kl == b.aux_kl
    for p, q in zip(learner.aux.head.parameters(), twin.aux.head.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=0, atol=0)
    dims = trainer.samplers[0].obs_dim, trainer.samplers[0].act_dim
    plain = TRPOLearner(
        *dims, cfg.trpo.model_copy(update={"aux_epochs": 0}), 0, twin.policy.input_dim
    )
    state = plain.state_dict()
    with pytest.raises(ValueError, match="'aux'"):
        twin.load_state_dict(state)


@pytest.mark.parametrize(
    ("section", "change", "message"),
    [
        ("env", {"critic_center": False}, "env.critic_center"),
        ("trpo", {"policy": "mlp", "fvp": "analytic"}, "set policy: gru, lstm or"),
    ],
)
def test_the_auxiliary_phase_is_refused_without_its_labels_or_its_gru(
    tmp_path, section, change, message
):
    import yaml

    raw = {"name": "aux", **_aux_sections()}
    raw[section].update(change)
    path = tmp_path / "aux.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=message) as err:
        load_experiment(path)
    assert "aux.yaml" in str(err.value)


def test_an_auxiliary_phase_that_owns_the_cell_gets_it_untouched_by_trpos_step():
    torch.set_num_threads(1)
    hist = {"policy": "histogram", "histogram_cells": 4, "histogram_basis": 5, "bptt_length": 0}
    trainer = LocalTrainer(_aux_config(**hist, aux_owns_cell=True, aux_posterior_weight=1.0))
    learner = trainer.learner
    seen = []
    run = learner.aux.run

    def spy(seq, labels):  # the cell as TRPO's step left it, and the rest of the policy
        seen.append([p.detach().clone() for p in learner.policy.parameters()])
        return run(seq, labels)

    learner.aux.run = spy
    before = [p.detach().clone() for p in learner.policy.parameters()]
    row = trainer.iterate()
    assert row["trpo_accepted"] and len(seen) == 1
    assert 0 < row["trpo_aux_posterior_nll"] < np.inf  # the posterior's cross-entropy is fitted
    params = list(learner.policy.parameters())
    in_cell = [id(p) in {id(q) for q in learner.policy.cell.parameters()} for p in params]

    def moved(a, b):
        return [not torch.equal(x, y) for x, y in zip(a, b, strict=True)]

    by_trpo, by_aux = moved(before, seen[0]), moved(seen[0], params)
    assert not any(m for m, c in zip(by_trpo, in_cell, strict=True) if c)
    assert any(m for m, c in zip(by_trpo, in_cell, strict=True) if not c)
    assert any(m for m, c in zip(by_aux, in_cell, strict=True) if c)


@pytest.mark.parametrize("field", ["aux_owns_cell", "aux_clones_policy"])
def test_the_auxiliary_phases_switches_need_the_phase(field):
    with pytest.raises(ValueError, match=field):
        TRPOConfig(**GRU, **{field: True})
    TRPOConfig(**GRU, **{field: True}, aux_epochs=1)
