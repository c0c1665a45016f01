"""The env factory: action rescaling, report 003's reward and terrain modes, success flag, bad ids."""

import numpy as np
import pytest

from softac.config import BipedalConfig, ConfigError, EnvConfig
from softac.envs import make_env


def test_actions_are_rescaled_from_unit_box_to_env_bounds():
    env = make_env(EnvConfig(id="Pendulum-v1"))
    assert env.action_space.low.tolist() == [-1.0] and env.action_space.high.tolist() == [1.0]
    # T(x, a, b) = a + (x + 1)(b - a) / 2 with [a, b] = [-2, 2]
    assert env.unwrapped.action_space.high.tolist() == [2.0]
    env.reset(seed=0)
    env.step(np.array([0.5], np.float32))
    assert env.unwrapped.last_u == pytest.approx(1.0)
    assert list(env.observation_space.spaces) == ["obs"]


def test_unknown_env_is_one_line():
    with pytest.raises(ConfigError, match="unknown env 'Pendulum-v9'.*did you mean") as e:
        make_env(EnvConfig(id="Pendulum-v9"))
    assert "\n" not in str(e.value)


def _run_until_done(env, action, seed=None):
    env.reset(seed=seed)
    total, steps = 0.0, 0
    while True:
        _, r, term, trunc, info = env.step(action)
        total, steps = total + r, steps + 1
        if term or trunc:
            return total, r, info, steps


def test_refined_reward_fall_is_minus_10_and_rest_times_10():
    raw = make_env(EnvConfig(id="BipedalWalker-v3"))
    refined = make_env(EnvConfig(id="BipedalWalker-v3", bipedal=BipedalConfig(refined_reward=True)))
    a = np.array([1.0, -1.0, 1.0, -1.0], np.float32)  # flails and falls
    t_raw, last_raw, info_raw, n_raw = _run_until_done(raw, a, seed=5)
    t_ref, last_ref, info_ref, n_ref = _run_until_done(refined, a, seed=5)
    assert n_raw == n_ref and last_raw == -100 and last_ref == -10
    assert t_ref == pytest.approx(10 * (t_raw + 100) - 10, rel=1e-4)
    assert info_raw["is_success"] is False


def _terrain(env, seed=None):
    env.reset(seed=seed)
    return np.array([p for poly, _ in env.unwrapped.terrain_poly for p in poly[0]])


def test_terrain_modes_fixed_vs_random():
    fixed = make_env(EnvConfig(id="BipedalWalkerHardcore-v3", bipedal=BipedalConfig(terrain="fixed", terrain_seed=2)))
    t1, t2 = _terrain(fixed, seed=0), _terrain(fixed)
    assert np.array_equal(t1, t2)
    rand = make_env(EnvConfig(id="BipedalWalkerHardcore-v3"))
    r1, r2 = _terrain(rand, seed=0), _terrain(rand)
    assert not np.array_equal(r1, r2)
    with pytest.raises(ConfigError, match="BipedalWalker only"):
        make_env(EnvConfig(id="Pendulum-v1", bipedal=BipedalConfig(refined_reward=True)))
