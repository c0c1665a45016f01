"""The Trackmania adapter: tmrl's documented full observation mapped to our leaves and actions."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import softac  # noqa: F401
from softac.config import ConfigError, EnvConfig
from softac.envs.trackmania import TrackmaniaAdapter, action_to_tmrl, leaves_from_tmrl


class FakeTmrl(gym.Env):
    """tmrl's TM20FULL format: (speed, gear, rpm, images[4, 64, 64], act1, act2); actions [gas, brake, steer]."""

    def __init__(self):
        one = spaces.Box(0.0, 1000.0, (1,))
        self.observation_space = spaces.Tuple((one, spaces.Box(0.0, 6, (1,)), spaces.Box(0.0, np.inf, (1,)),
                                               spaces.Box(0.0, 255.0, (4, 64, 64)), spaces.Box(-1, 1, (3,)),
                                               spaces.Box(-1, 1, (3,))))
        self.action_space = spaces.Box(-1.0, 1.0, (3,))
        self.sent = []
        self.t = 0

    def _obs(self, act):
        img = np.full((4, 64, 64), 10 * self.t, np.uint8)
        return (np.array([120.0 + self.t], np.float32), np.array([3.0], np.float32), np.array([6000.0], np.float32),
                img, np.asarray(act, np.float32), np.zeros(3, np.float32))

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return self._obs(np.zeros(3)), {}

    def step(self, action):
        self.sent.append(np.asarray(action))
        self.t += 1
        return self._obs(action), 0.5, self.t >= 3, False, {}


def test_observation_and_action_mapping():
    env = TrackmaniaAdapter(FakeTmrl())
    assert env.observation_space["image"].shape == (4, 64, 64)
    assert env.observation_space["state"].shape == (9,)
    obs, _ = env.reset()
    assert obs["image"].dtype == np.uint8 and obs["image"].shape == (4, 64, 64)
    assert np.allclose(obs["state"][:3], [1.2, 0.5, 0.6])
    obs, r, terminated, truncated, _ = env.step(np.array([-0.25, 0.75, 0.1]))  # steer, gas, brake
    assert np.allclose(env.env.sent[-1], [0.75, 0.1, -0.25])  # tmrl's gas, brake, steer
    assert np.allclose(obs["state"][3:6], [0.75, 0.1, -0.25]) and r == 0.5 and obs["image"][0, 0, 0] == 10
    assert env.frame_stacks == ("image",)


def test_colour_screenshots_become_gray_and_bad_formats_say_so():
    colour = (np.array([1.0]), np.array([1.0]), np.array([1.0]), np.full((4, 8, 8, 3), [255, 0, 0], np.float32))
    assert leaves_from_tmrl(colour)["image"][0, 0, 0] == 76
    with pytest.raises(ValueError, match="full observation"):
        leaves_from_tmrl((np.array([1.0]), np.zeros((4, 19))))
    assert np.allclose(action_to_tmrl([2.0, -1.0, 0.5]), [0.0, 0.5, 1.0])


def test_missing_tmrl_is_one_line():
    from softac.envs import make_env

    try:
        import tmrl  # noqa: F401
        pytest.skip("tmrl is installed")
    except ImportError:
        pass
    with pytest.raises(ConfigError) as e:
        make_env(EnvConfig(id="softac/Trackmania-v0"))
    assert "pip install tmrl" in str(e.value) and "\n" not in str(e.value)


def test_the_trackmania_preset_is_the_asymmetric_agent_on_the_game():
    from softac.config import load_config

    cfg = load_config("racing-trackmania")
    assert cfg.env.id == "softac/Trackmania-v0" and cfg.env.kwargs == {}
    assert cfg.algo.actor_keys == ("image",) and cfg.algo.critic_keys == ("image", "state")
    with pytest.raises(ValueError, match="takes no env.kwargs"):
        from softac.envs.trackmania import make_trackmania
        make_trackmania(size=64)
