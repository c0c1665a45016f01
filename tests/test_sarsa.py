"""Linear SARSA: the update on a 3-state chain, on-policy action reuse, the memory refusal, resume, MountainCar."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from softac import cli
from softac.algos.sarsa import SARSALearner, sarsa_td_error
from softac.config import ConfigError, load_config
from softac.train import train
from softac.train.collector import Transition


def _chain_sarsa(**over):
    cfg = load_config("pendulum", ["algo=sarsa", "algo.bins=3", "algo.obs_low=[0.0]", "algo.obs_high=[3.0]",
                                   "algo.action_bins=2", "algo.lr=0.5", "algo.gamma=0.9", "algo.epsilon_start=0.0",
                                   "algo.epsilon_end=0.0", *[f"algo.{k}={v}" for k, v in over.items()]]).algo
    space = gym.spaces.Dict({"obs": gym.spaces.Box(0.0, 3.0, (1,), np.float32)})
    return SARSALearner(cfg, space, action_dim=1)


def _step(algo, s, r, s_next, terminated=False):
    control = algo.act({"obs": torch.tensor([[s]])})
    tr = Transition({"obs": np.array([[s]], np.float32)}, control.numpy(), np.array([r]),
                    {"obs": np.array([[s_next]], np.float32)}, np.array([terminated]), np.array([terminated]))
    algo.observe(tr)
    return control.item()


def test_update_on_a_three_state_chain():
    # States 0, 1, 2 are the bins of [0, 3); actions 0 and 1 are the controls -1 and +1; greedy (epsilon 0).
    algo = _chain_sarsa()
    assert algo.actor.controls.flatten().tolist() == [-1.0, 1.0]
    w = algo.actor.weight
    w.copy_(torch.tensor([[0.0, 1.0], [2.0, 0.0], [0.0, 4.0]]))
    # s0 --A=1 (Q 1), r=-1--> s1, A'=0 (Q 2): delta = -1 + .9 * 2 - 1 = -0.2, w[0,1] = 1 + .5 * -.2 = 0.9
    assert _step(algo, 0.5, -1.0, 1.5) == 1.0
    assert w[0, 1].item() == pytest.approx(0.9)
    # s1 takes A'=0 (on-policy), r=0 --> s2, A''=1 (Q 4): delta = 0 + .9 * 4 - 2 = 1.6, w[1,0] = 2 + .8 = 2.8
    assert _step(algo, 1.5, 0.0, 2.5) == -1.0
    assert w[1, 0].item() == pytest.approx(2.8)
    # s2 takes A''=1, r=10, terminal: delta = 10 - 4 = 6 (no bootstrap), w[2,1] = 4 + 3 = 7
    assert _step(algo, 2.5, 10.0, 0.5, terminated=True) == 1.0
    assert w[2, 1].item() == pytest.approx(7.0)
    assert torch.allclose(w, torch.tensor([[0.0, 0.9], [2.8, 0.0], [0.0, 7.0]]))
    assert sarsa_td_error(torch.tensor(4.0), torch.tensor(10.0), torch.tensor(0.0), torch.tensor(123.0)).item() == 6.0


def test_the_next_action_is_the_one_bootstrapped_from():
    algo = _chain_sarsa(epsilon_start=1.0, epsilon_end=1.0)  # uniformly random: A' must still be reused
    torch.manual_seed(0)
    for _ in range(20):
        _step(algo, 0.5, 0.0, 1.5)
        a_next, keep = algo._next
        assert bool(keep) and algo.act({"obs": torch.tensor([[1.5]])}).item() == algo.actor.controls[a_next].item()


def test_memory_is_stated_and_a_too_large_table_is_refused_in_one_line(capsys, tmp_path):
    algo = _chain_sarsa()
    assert "3 bins ^ 1 state dims = 3 one-hot features x 2 actions" in algo.summary()
    code = cli.main(["train", "pendulum", "env.id=BipedalWalker-v3", "algo=sarsa", "run.total_steps=10",
                     f"run.out_dir={tmp_path}"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert not any(tmp_path.iterdir())  # the refused run left no directory behind
    assert "10^24" in err and "max_memory_mb" in err and "fewer bins" in err
    space = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)})
    cfg = load_config("pendulum", ["algo=sarsa"]).algo
    with pytest.raises(ConfigError, match="unbounded.*give algo.obs_low and algo.obs_high"):
        SARSALearner(cfg, space, 1)
    # A frame stack's 16k pixels: bins^dims has ~7,800 digits, past Python's int-to-str limit.
    pixels = gym.spaces.Dict({"obs": gym.spaces.Box(0, 255, (4, 64, 64), np.uint8)})
    with pytest.raises(ConfigError, match=r"3\^16384 = 1\.42e\+7817 features .* over algo.max_memory_mb"):
        SARSALearner(load_config("pendulum", ["algo=sarsa", "algo.bins=3"]).algo, pixels, 3)


def _tiny(*extra):
    return load_config("pendulum", ["env.id=MountainCarContinuous-v0", "algo=sarsa", "algo.bins=8", "algo.action_bins=2",
                                    "algo.lr=0.2", "algo.epsilon_start=0.1", "algo.epsilon_end=0.0",
                                    "algo.epsilon_decay_steps=30000", "run.total_steps=600", "run.eval_every=100000",
                                    "run.eval_episodes=1", "run.checkpoint_every=300", "run.progress=false",
                                    "run.threads=1", *extra])


def test_resume_reproduces_the_uninterrupted_run(straight_and_resumed):
    (_, a, sa), (_, b, sb) = straight_and_resumed(_tiny)
    assert sa["algo"]["steps"] == sb["algo"]["steps"] == 600
    assert torch.equal(a.actor.weight, b.actor.weight) and a.actor.weight.abs().sum() > 0


def test_learns_mountain_car(tmp_path):
    # The greedy policy of the untouched table pushes left forever (return -99.9); reaching the flag gives ~+90.
    res = train(_tiny("run.total_steps=10000", "run.eval_episodes=3", "run.seed=0"), run_dir=tmp_path / "mc")
    assert res.final_eval["return_mean"] > 50, res.final_eval["return_mean"]
