"""Periodic resets (algo.reset_every, algo.reset): the nets go back to the weights they were built with, their Adam
state is cleared, the targets follow the critics, alpha stays; the loop resets at the same steps in a resumed run."""

from __future__ import annotations

import pytest
import torch

from softac.algos.sac import SACLearner
from softac.config import ConfigError, SACConfig, load_config

from test_fast_path import ACT, SPACE, _buffer, _updates


def _built(seed=0, **kw):
    torch.manual_seed(seed)
    return SACLearner(SACConfig(hidden_sizes=(16, 16), batch_size=32, lr_actor=1e-3, lr_critic=1e-3, lr_alpha=1e-2,
                                reset_every=1000, **kw), SPACE, ACT)


def _same(a, b) -> bool:
    return all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters()))


@pytest.mark.parametrize("precision", ["fp32", "fp32-fused"], ids=["autograd", "hand-written"])
def test_reset_restores_the_initial_weights_and_a_fresh_adam(precision):
    """After 5 updates and a reset, actor, critics and targets are the weights a learner built from the same seed
    has, no Adam moment survives, and alpha keeps its learned value; the next update is then the update a fresh
    learner with that alpha takes (Adam's first step again: a cleared step count, not merely zeroed moments)."""
    algo, fresh = _built(precision=precision), _built(precision=precision)
    buf = _buffer()
    _updates(algo, buf, 5)
    assert not _same(algo.actor, fresh.actor) and not _same(algo.critic, fresh.critic)
    log_alpha = algo.log_alpha.detach().clone()
    assert log_alpha != fresh.log_alpha
    alpha_moment = algo.alpha_opt.state[algo.log_alpha]["exp_avg"].clone()
    algo.reset_networks()
    for net in ("actor", "critic", "critic_target"):
        assert _same(getattr(algo, net), getattr(fresh, net)), net
    assert not algo.actor_opt.state and not algo.critic_opt.state
    assert torch.equal(algo.log_alpha, log_alpha)
    assert torch.equal(algo.alpha_opt.state[algo.log_alpha]["exp_avg"], alpha_moment)
    with torch.no_grad():
        fresh.log_alpha.copy_(log_alpha)
    fresh.alpha_opt.load_state_dict(algo.alpha_opt.state_dict())
    _updates(algo, buf, 1, seed=7)
    _updates(fresh, buf, 1, seed=7)
    for net in ("actor", "critic", "critic_target"):
        for p, q in zip(getattr(algo, net).parameters(), getattr(fresh, net).parameters()):
            torch.testing.assert_close(p, q, rtol=0, atol=0)


def test_reset_of_the_actor_alone_keeps_the_critics():
    algo, fresh = _built(reset=("actor",)), _built()
    _updates(algo, _buffer(), 3)
    critic = [p.clone() for p in algo.critic.parameters()]
    target = [p.clone() for p in algo.critic_target.parameters()]
    critic_state = {k: v["exp_avg"].clone() for k, v in enumerate(algo.critic_opt.state.values())}
    algo.reset_networks()
    assert _same(algo.actor, fresh.actor) and not algo.actor_opt.state
    assert all(torch.equal(p, q) for p, q in zip(algo.critic.parameters(), critic))
    assert all(torch.equal(p, q) for p, q in zip(algo.critic_target.parameters(), target))
    assert all(torch.equal(v["exp_avg"], critic_state[k]) for k, v in enumerate(algo.critic_opt.state.values()))


def test_a_reset_needs_a_net():
    with pytest.raises(ConfigError, match="reset_every=1000 resets no net: algo.reset is empty"):
        load_config("pendulum", ["algo.reset_every=1000", "algo.reset=[]"])
    with pytest.raises(ConfigError, match=r"algo.reset\[0\]: 'alpha' is not valid"):
        load_config("pendulum", ["algo.reset_every=1000", "algo.reset=[alpha]"])


def test_the_loop_resets_after_each_multiple_and_a_resumed_run_alike(tmp_path, tiny_cfg, monkeypatch):
    """reset_every=150 over 450 steps: resets after steps 150 and 300 (after their checkpoints), none after the
    last; a run stopped at 150 and resumed resets at the same steps and ends with the same weights and returns."""
    from softac.callbacks import Callback
    from softac.policy import load_learner
    from softac.train import train

    at: list[int] = []

    class LastStep(Callback):
        def on_step(self, trainer):
            self.step = trainer.step

    last = LastStep()
    reset = SACLearner.reset_networks
    monkeypatch.setattr(SACLearner, "reset_networks", lambda self: (at.append(last.step), reset(self)))
    make = lambda *o: tiny_cfg("algo.reset_every=150", "algo.learning_starts=100", "buffer.save_with_checkpoint=true",
                               "run.checkpoint_every=150", "run.total_steps=450", *o)
    straight = train(make(), run_dir=tmp_path / "straight", callbacks=last)
    assert at == [150, 300]
    at.clear()
    train(make("run.total_steps=150"), run_dir=tmp_path / "resumed", callbacks=last)
    assert at == []  # the last step's reset is left to a run that goes on
    resumed = train(make(), resume=True, run_dir=tmp_path / "resumed", callbacks=last)
    assert at == [150, 300]
    (_, a, _), (_, b, _) = load_learner(tmp_path / "straight"), load_learner(tmp_path / "resumed")
    for net in ("actor", "critic", "critic_target"):
        assert _same(getattr(a, net), getattr(b, net)), net
    assert straight.final_eval["returns"] == resumed.final_eval["returns"]
