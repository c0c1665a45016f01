"""Replay ring wrap-around and the collector's handling of time limits vs terminations."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from softac.buffers import ReplayBuffer
from softac.config import EnvConfig
from softac.envs import make_vector_env
from softac.train.collector import Collector

SPACE = gym.spaces.Dict({"obs": gym.spaces.Box(-10, 10, (2,), np.float32), "img": gym.spaces.Box(0, 255, (3, 4, 4), np.uint8)})


def _obs(v, n=1):
    return {"obs": np.full((n, 2), v, np.float32), "img": np.full((n, 3, 4, 4), v, np.uint8)}


def test_buffer_keeps_leaf_dtypes_and_wraps_around_fifo():
    buf = ReplayBuffer(4, SPACE, 1, gamma=0.9, batch_size=8, seed=0)
    assert buf.obs["img"].dtype == torch.uint8 and buf.obs["obs"].dtype == torch.float32
    for t in range(6):
        buf.add(_obs(t), np.zeros((1, 1)), np.array([t]), _obs(t + 1), np.array([t == 5]))
    assert len(buf) == 4 and buf.pos == 2
    # Slots 0, 1 were overwritten by transitions 4, 5 (oldest first out).
    assert buf.reward.tolist() == [4.0, 5.0, 2.0, 3.0]
    assert buf.obs["img"][1, 0, 0, 0].item() == 5 and buf.next_obs["obs"][1, 0].item() == 6
    batch = buf.sample()
    assert set(batch.reward.tolist()) <= {2.0, 3.0, 4.0, 5.0}
    # discount = gamma (1 - terminated): only transition 5 is terminal.
    for r, d in zip(batch.reward.tolist(), batch.discount.tolist()):
        assert d == pytest.approx(0.0 if r == 5.0 else 0.9)


def test_buffer_adds_several_envs_across_the_wrap():
    buf = ReplayBuffer(5, SPACE, 1, gamma=0.9, batch_size=4)
    buf.add(_obs(1, 3), np.zeros((3, 1)), np.array([1, 2, 3]), _obs(2, 3), np.zeros(3))
    buf.add(_obs(1, 3), np.zeros((3, 1)), np.array([4, 5, 6]), _obs(2, 3), np.zeros(3))
    assert buf.reward.tolist() == [6.0, 2.0, 3.0, 4.0, 5.0] and buf.pos == 1 and len(buf) == 5


def test_time_limit_stores_true_final_obs_and_bootstraps():
    envs = make_vector_env(EnvConfig(id="Pendulum-v1", max_episode_steps=5))
    buf = ReplayBuffer(100, envs.single_observation_space, 1, gamma=0.99, batch_size=4)
    col = Collector(envs, buf)
    col.reset(seed=3)
    for _ in range(7):
        episodes = col.step(np.zeros((1, 1), np.float32))
        if episodes:
            assert episodes[0].length == 5
    # Transition 4 ends the episode by truncation: not terminal, and next_obs is the real last state,
    # which continues obs (not the reset state that starts transition 5).
    assert buf.terminated[:7].tolist() == [0.0] * 7
    final = buf.next_obs["obs"][4]
    assert not torch.equal(final, buf.obs["obs"][5])
    # The pendulum's state evolves continuously: the final obs is one step from obs[4].
    assert torch.allclose(final[:2], buf.obs["obs"][4][:2], atol=0.3)
    assert torch.equal(buf.next_obs["obs"][3], buf.obs["obs"][4])
    envs.close()


class _Terminates(gym.Env):
    """Terminates after 3 steps; obs counts steps."""

    observation_space = gym.spaces.Box(-100, 100, (1,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action):
        self.t += 1
        return np.array([self.t], np.float32), 1.0, self.t == 3, False, {}


gym.register("softac-test/Terminates-v0", entry_point=_Terminates, max_episode_steps=10)


def test_termination_is_stored_and_final_obs_kept():
    envs = make_vector_env(EnvConfig(id="softac-test/Terminates-v0"))
    buf = ReplayBuffer(10, envs.single_observation_space, 1, gamma=0.5, batch_size=2)
    col = Collector(envs, buf)
    col.reset(seed=0)
    eps = [e for _ in range(4) for e in col.step(np.zeros((1, 1), np.float32))]
    assert [(e.ret, e.length) for e in eps] == [(3.0, 3)]
    assert buf.terminated[:4].tolist() == [0.0, 0.0, 1.0, 0.0]
    assert buf.next_obs["obs"][:4, 0].tolist() == [1.0, 2.0, 3.0, 1.0]  # 3.0: the true final obs, not the reset 0.0
    assert buf.obs["obs"][:4, 0].tolist() == [0.0, 1.0, 2.0, 0.0]
    envs.close()
