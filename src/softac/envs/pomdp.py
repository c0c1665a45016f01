"""Partially observed variants of a task, as env settings (``env.pomdp``), not as new envs.

* ``mask``: drop the velocity or the position dims of the observation, as pomdp-baselines (Ni et al. 2022) and
  the RL Zoo's NoVel envs do; which dims are which is a per-env table, read off each env's documentation
  (Gymnasium's MuJoCo pages give Hopper's and Walker2d's observation layout with the default
  ``exclude_current_positions_from_observation=True``).
* ``flicker_p``: the whole observation is zeroed with probability p (Hausknecht & Stone 2015's flickering Atari).
* ``noise_std``: Gaussian noise on every observed dim.

The random draws come from the env's own generator, so that a replayed episode (``Replayable``, exact
``--resume``) sees the same flicker and noise again.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import gymnasium as gym
import numpy as np

from softac.schema import ConfigError, bounded


@dataclass(frozen=True)
class PomdpConfig:
    """Partial observability as a setting of any Box-observation env (``env.pomdp.*``, softac.envs.pomdp): the
    velocity- or position-masked tasks of pomdp-baselines and the RL Zoo's NoVel envs, flicker and noise."""

    mask: Literal["none", "velocities", "positions"] = "none"
    """Observation dims dropped: ``velocities`` (the RL Zoo's NoVel: Pendulum-v1 keeps cos, sin and drops the angular
    velocity) or ``positions``, from a per-env table (Pendulum, InvertedPendulum, Hopper, Walker2d, HalfCheetah,
    BipedalWalker); another env is refused."""
    flicker_p: float = bounded(0.0, 0.0, 1.0)
    """Probability that a whole observation is zeroed (flickering observations, Hausknecht & Stone 2015)."""
    noise_std: float = bounded(0.0, 0.0)
    """Std of Gaussian noise added to every observed dim (after the mask)."""



# env id -> (observation dims, {part: indices}); -vN versions with the same layout share an entry.
_PENDULUM = (3, {"positions": (0, 1), "velocities": (2,)})           # cos th, sin th | th-dot
_INVERTED_PENDULUM = (4, {"positions": (0, 1), "velocities": (2, 3)})  # x, th | x-dot, th-dot
_HOPPER = (11, {"positions": tuple(range(0, 5)), "velocities": tuple(range(5, 11))})  # qpos[1:] | qvel
_WALKER = (17, {"positions": tuple(range(0, 8)), "velocities": tuple(range(8, 17))})  # qpos[1:] | qvel
# BipedalWalker: hull angle, angular velocity, vx, vy, then per leg (hip angle, hip speed, knee angle, knee speed,
# contact), then 10 lidar ranges; contacts and lidar are neither.
_BIPEDAL = (24, {"positions": (0, 4, 6, 9, 11), "velocities": (1, 2, 3, 5, 7, 10, 12)})
OBS_PARTS: dict[str, tuple[int, dict[str, tuple[int, ...]]]] = {
    "Pendulum-v1": _PENDULUM,
    "InvertedPendulum-v4": _INVERTED_PENDULUM, "InvertedPendulum-v5": _INVERTED_PENDULUM,
    "Hopper-v4": _HOPPER, "Hopper-v5": _HOPPER,
    "Walker2d-v4": _WALKER, "Walker2d-v5": _WALKER,
    "HalfCheetah-v4": _WALKER, "HalfCheetah-v5": _WALKER,  # the same 8 | 9 split of qpos[1:] | qvel
    "BipedalWalker-v3": _BIPEDAL, "BipedalWalkerHardcore-v3": _BIPEDAL,
}


def is_set(cfg: PomdpConfig) -> bool:
    return cfg != PomdpConfig()


def kept_dims(env_id: str, shape: tuple[int, ...], mask: str) -> np.ndarray:
    """The observation dims ``mask`` keeps for ``env_id`` (all for ``none``); an env not in the table, or one
    whose observation has another size than the table's, is refused in one line."""
    n = int(np.prod(shape))
    if mask == "none":
        return np.arange(n)
    base = env_id.split(":")[-1]
    if base not in OBS_PARTS:
        raise ConfigError(f"env.pomdp.mask={mask}: softac knows which observation dims are velocities and positions "
                          f"for {', '.join(OBS_PARTS)} only, not {env_id}; use env.pomdp.mask=none (flicker_p and "
                          f"noise_std work on any Box observation) or your own wrapper (env.wrappers)")
    dims, parts = OBS_PARTS[base]
    if len(shape) != 1 or n != dims:
        raise ConfigError(f"env.pomdp.mask={mask}: {env_id}'s table is for its {dims}-dim observation and this one "
                          f"has shape {tuple(shape)} (another env.kwargs setting?); use env.pomdp.mask=none")
    return np.array([i for i in range(n) if i not in parts[mask]])


class PartialObservation(gym.ObservationWrapper):
    """A Box observation with dims dropped (``mask``), zeroed with probability ``flicker_p``, and noised."""

    def __init__(self, env: gym.Env, cfg: PomdpConfig, env_id: str):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box):
            raise ConfigError(f"env.pomdp: {env_id} has a {type(space).__name__} observation; the partial-observation "
                              f"settings apply to a Box observation; leave env.pomdp at its defaults")
        self.cfg = cfg
        self.keep = kept_dims(env_id, space.shape, cfg.mask)
        low, high = space.low.reshape(-1)[self.keep], space.high.reshape(-1)[self.keep]
        if cfg.flicker_p > 0:  # a zeroed observation must lie in the space
            low, high = np.minimum(low, 0), np.maximum(high, 0)
        if cfg.noise_std > 0:
            low, high = np.full_like(low, -np.inf), np.full_like(high, np.inf)
        shape = space.shape if cfg.mask == "none" else (len(self.keep),)
        self.observation_space = gym.spaces.Box(low.reshape(shape), high.reshape(shape), dtype=space.dtype)

    def observation(self, observation):
        x = np.asarray(observation).reshape(-1)[self.keep].reshape(self.observation_space.shape)
        rng = self.env.unwrapped.np_random
        if self.cfg.flicker_p > 0 and rng.random() < self.cfg.flicker_p:
            x = np.zeros_like(x)
        if self.cfg.noise_std > 0:
            x = x + rng.normal(0.0, self.cfg.noise_std, x.shape)
        return x.astype(self.observation_space.dtype, copy=False)


def partially_observed(env: gym.Env, cfg: PomdpConfig, env_id: str) -> gym.Env:
    """``env`` as ``env.pomdp`` says (itself where nothing is set)."""
    return PartialObservation(env, cfg, env_id) if is_set(cfg) else env
