"""Schedules: hand-computed values at chosen steps, every learner applying them, the fast path taking the scheduled
learning rate without compiling again, and a resumed run continuing the schedule exactly."""

import copy
import math
import re

import gymnasium as gym
import numpy as np
import pytest
import torch

from softac.algos import make_algo
from softac.callbacks import Callback
from softac.config import ConfigError, PPOConfig, SACConfig, TD3Config, load_config, replace
from softac.log import read_csv
from softac.schedules import lr_factor, progress, shape, value
from softac.train.loop import train

SPACE = gym.spaces.Dict({"obs": gym.spaces.Box(-1.0, 1.0, (3,), np.float32)})


def test_schedule_values_at_chosen_steps():
    # linear from 1 to the floor 0.1: at a quarter of the run 1 - 0.9 / 4 = 0.775
    assert lr_factor("linear", 0.1, 0.0) == 1.0 and lr_factor("linear", 0.1, 1.0) == pytest.approx(0.1)
    assert lr_factor("linear", 0.1, progress(25_000, 100_000)) == pytest.approx(0.775)
    # cosine: half way is half way; at a quarter, 1 - 0.8 (1 - cos(pi / 4)) / 2 = 0.88284 with floor 0.2
    assert lr_factor("cosine", 0.0, 0.5) == pytest.approx(0.5)
    assert lr_factor("cosine", 0.2, 0.25) == pytest.approx(0.882843, abs=1e-6)
    assert lr_factor("cosine", 0.2, 1.0) == pytest.approx(0.2)
    assert all(lr_factor("constant", 0.3, p) == 1.0 for p in (0.0, 0.4, 1.0))
    # the exploration setting: SAC's target entropy from -1 to -3, three quarters of the way at 75 %
    assert value("linear", -1.0, -3.0, 0.75) == pytest.approx(-2.5)
    assert progress(150, 100) == 1.0 and shape("linear", 2.0) == 1.0  # past the end the end value holds
    with pytest.raises(ValueError, match="unknown schedule 'step'"):
        shape("step", 0.5)


def test_every_learner_applies_its_schedules():
    sac = make_algo(SACConfig(hidden_sizes=(8,), lr_actor=1e-3, lr_critic=2e-3, lr_alpha=4e-3, lr_schedule="linear",
                              lr_floor=0.5, exploration_schedule="linear", exploration_end=-5.0), SPACE, 2)
    sac.schedules.at(0.5)  # lr x (1 - 0.5 x 0.5) = x 0.75; H-bar from -2 (-dim A) half way to -5
    assert [o.param_groups[0]["lr"] for o in (sac.actor_opt, sac.critic_opt, sac.alpha_opt)] == \
        pytest.approx([0.75e-3, 1.5e-3, 3e-3])
    assert sac.target_entropy == pytest.approx(-3.5)
    assert sac.schedules.values["lr_critic"] == pytest.approx(1.5e-3)
    td3 = make_algo(TD3Config(hidden_sizes=(8,), lr_schedule="cosine", exploration_schedule="linear",
                              exploration_sigma=0.4, exploration_end=0.0), SPACE, 2)
    td3.schedules.at(0.5)
    assert td3.actor_opt.param_groups[0]["lr"] == pytest.approx(0.5e-3) and td3.noise.sigma == pytest.approx(0.2)
    ppo = make_algo(PPOConfig(hidden_sizes=(8,), lr=1e-3, lr_schedule="linear"), SPACE, 2)
    ppo.schedules.at(0.9)
    assert ppo.opt.param_groups[0]["lr"] == pytest.approx(1e-4)
    assert not make_algo(SACConfig(hidden_sizes=(8,)), SPACE, 2).schedules.active  # the loop then calls nothing


def test_schedule_settings_are_checked():
    for overrides, message in [(["algo.exploration_schedule=linear"], "a schedule needs the value it ends at"),
                               (["algo.exploration_end=-3"], "an end value a schedule"),
                               (["algo.exploration_schedule=cosine", "algo.exploration_end=-3", "algo.learn_alpha=false"],
                                "algo.learn_alpha is false"),
                               (["algo.lr_floor=1.5"], "algo.lr_floor: 1.5 is out of range; valid: [0.0, 1.0]"),
                               (["algo.lr_schedule=step"], "expected one of 'constant', 'linear', 'cosine'")]:
        with pytest.raises(ConfigError, match=re.escape(message)):
            load_config("pendulum", overrides)
    with pytest.raises(ConfigError, match="TD3's exploration noise sigma at the end of the run; valid: >= 0"):
        load_config("pendulum-td3", ["algo.exploration_schedule=linear", "algo.exploration_end=-0.1"])


def _sac_pair(**kw):
    cfg = dict(hidden_sizes=(16, 16), batch_size=16, lr_actor=1e-3, lr_critic=1e-3, lr_alpha=1e-3,
               lr_schedule="linear", lr_floor=0.0, exploration_schedule="linear", exploration_end=-4.0, **kw)
    torch.manual_seed(0)
    ref = make_algo(SACConfig(precision="fp32", **cfg), SPACE, 2)
    torch.manual_seed(0)
    fast = make_algo(SACConfig(precision="fp32-fused", **cfg), SPACE, 2)
    fast.load_state_dict(ref.state_dict())
    assert fast.pure_step and not ref.pure_step
    return ref, fast


def _batches(n, b=16, seed=0):
    from softac.buffers.replay import Batch

    g = torch.Generator().manual_seed(seed)
    r = lambda *shape: torch.rand(*shape, generator=g) * 2 - 1
    return [Batch({"obs": r(b, 3)}, r(b, 2), r(b), {"obs": r(b, 3)}, torch.full((b,), 0.99)) for _ in range(n)]


def test_the_hand_written_update_takes_the_scheduled_steps():
    """With the lrs and H-bar moving between updates, the hand-written update takes the reference path's steps,
    which are not the constant schedule's."""
    ref, fast = _sac_pair()
    const = make_algo(SACConfig(precision="fp32", hidden_sizes=(16, 16), batch_size=16, lr_actor=1e-3,
                                lr_critic=1e-3, lr_alpha=1e-3), SPACE, 2)
    const.load_state_dict(copy.deepcopy(ref.state_dict()))
    for i, batch in enumerate(_batches(3)):
        for algo in (ref, fast, const):
            algo.schedules.at(0.4 * i)
            torch.manual_seed(i)
            metrics = algo.update(batch)
        assert torch.isfinite(metrics["loss_alpha"])
    for a, b in zip(ref.actor.parameters(), fast.actor.parameters()):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)
    for a, b in zip(ref.critic.parameters(), fast.critic.parameters()):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(fast.log_alpha, ref.log_alpha)
    assert not torch.allclose(const.log_alpha, ref.log_alpha)
    assert any(not torch.allclose(a, b) for a, b in zip(const.actor.parameters(), ref.actor.parameters()))


def test_a_schedule_compiles_the_hand_written_update_once():
    """The lrs and the target entropy are inputs of the compiled graph, not constants: new values at every update
    trace no second graph (Dynamo's guards are what would recompile; a counting backend sees every graph)."""
    import torch._dynamo

    _, fast = _sac_pair()
    graphs = []

    def counting_backend(gm, example_inputs):
        graphs.append(gm)
        return gm.forward

    torch._dynamo.reset()
    step = fast._step.step
    step.step = torch.compile(step.fn, fullgraph=True, dynamic=False, backend=counting_backend)
    before = [p.clone() for p in fast.actor.parameters()]
    for i, batch in enumerate(_batches(4)):
        fast.schedules.at(0.25 * i)
        fast.update(batch)
    assert len(graphs) == 1
    assert fast._step.scheduled.tensors[0].item() == pytest.approx(1e-3 * 0.25)  # the last lr reached it
    assert any(not torch.equal(a, b) for a, b in zip(before, fast.actor.parameters()))
    torch._dynamo.reset()


class _StopAt(Callback):
    def __init__(self, step):
        self.step = step

    def on_step(self, trainer):
        return trainer.step < self.step


def _tiny(tmp_path, name, **over):
    cfg = load_config("pendulum", [f"run.out_dir={tmp_path}", f"run.name={name}", "run.total_steps=160",
                                   "run.eval_every=80", "run.eval_episodes=1", "run.checkpoint_every=1000",
                                   "run.log_every=20", "run.progress=false", "algo.learning_starts=40",
                                   "algo.batch_size=8", "algo.hidden_sizes=[8]", "algo.lr_schedule=cosine",
                                   "algo.lr_floor=0.1", "algo.exploration_schedule=linear",
                                   "algo.exploration_end=-2", "buffer.save_with_checkpoint=true",
                                   "env.max_episode_steps=40"])
    return replace(cfg, **over) if over else cfg


def test_a_resumed_run_continues_the_schedule(tmp_path):
    whole = train(_tiny(tmp_path, "whole"))
    cut = _tiny(tmp_path, "cut")
    train(cut, callbacks=_StopAt(100))
    resumed = train(cut, resume=True)
    assert whole.steps == resumed.steps == 160
    a, b = read_csv(whole.run_dir / "train.csv"), read_csv(resumed.run_dir / "train.csv")
    assert [r["step"] for r in a] == [r["step"] for r in b]
    for ra, rb in zip(a, b):
        assert ra["lr_actor"] == rb["lr_actor"] and ra["target_entropy"] == rb["target_entropy"]
    # the values are the schedule's at the step each row's updates ran at (row 160: step 159's)
    last = a[-1]
    assert last["lr_actor"] == pytest.approx(1e-3 * lr_factor("cosine", 0.1, 159 / 160))
    assert last["target_entropy"] == pytest.approx(value("linear", -1.0, -2.0, 159 / 160))
    assert math.isclose(a[0]["lr_critic"], 1e-3 * lr_factor("cosine", 0.1, 19 / 160))
