"""Creating, wrapping and seeding envs, in one place."""

from __future__ import annotations

import difflib
import random

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from softac.config import ConfigError, EnvConfig
from softac.envs.wrappers import BipedalWalkerTask, DictObs, Replayable


def seed_everything(seed: int) -> np.random.Generator:
    """Seed Python, numpy and torch; returns the numpy generator the loop draws from."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def _check_id(env_id: str) -> None:
    if env_id not in gym.registry:
        close = difflib.get_close_matches(env_id, list(gym.registry), 3)
        hint = f"did you mean {', '.join(close)}? " if close else ""
        raise ConfigError(f"env.id: unknown env {env_id!r}; {hint}any registered Gymnasium id is valid")


def make_env(cfg: EnvConfig, render_mode: str | None = None) -> gym.Env:
    """One env with softac's wrappers: dict leaves, actions in [-1, 1], task options, replayable episodes."""
    if cfg.id.startswith("parking"):
        from softac.envs.parking import make_parking  # imports highway-env only when parking is asked for

        return Replayable(make_parking(cfg, render_mode))
    if cfg.parking != type(cfg.parking)():
        raise ConfigError(f"env.parking applies to highway-env's parking-v0 only, not {cfg.id}")
    _check_id(cfg.id)
    kwargs = dict(cfg.kwargs)
    if cfg.max_episode_steps is not None:
        kwargs["max_episode_steps"] = cfg.max_episode_steps
    try:
        if render_mode is not None:
            kwargs["render_mode"] = render_mode
        env = gym.make(cfg.id, **kwargs)
    except TypeError as e:
        raise ConfigError(f"env.kwargs: {cfg.id} refused them: {e}") from None
    except gym.error.DependencyNotInstalled as e:
        raise ConfigError(f"env.id: {cfg.id} needs a package that is missing: {str(e).splitlines()[0]}") from None
    if cfg.id.startswith("BipedalWalker"):
        env = BipedalWalkerTask(env, cfg.refined_reward, cfg.terrain, cfg.terrain_seed)
    elif cfg.refined_reward or cfg.terrain != "random":
        raise ConfigError(f"env.refined_reward / env.terrain apply to BipedalWalker only, not {cfg.id}")
    space = env.action_space
    if not isinstance(space, gym.spaces.Box):
        raise ConfigError(f"env.id: {cfg.id} has a {type(space).__name__} action space; softac needs a continuous Box")
    if not (np.all(space.low == -1) and np.all(space.high == 1)):
        # Report 001's T(x, a, b) = a + (x + 1)(b - a) / 2: the policy always acts in [-1, 1].
        env = gym.wrappers.RescaleAction(env, np.full(space.shape, -1, np.float32), np.full(space.shape, 1, np.float32))
    if not isinstance(env.observation_space, gym.spaces.Dict):
        env = DictObs(env)
    return Replayable(env)


def make_vector_env(cfg: EnvConfig, n_envs: int | None = None, render_mode: str | None = None):
    """``n_envs`` envs behind Gymnasium's vector API, autoresetting in the same step (final obs in info)."""
    n = cfg.n_envs if n_envs is None else n_envs
    make_env(cfg).close()  # fail here, in this process, with a readable error
    fns = [lambda: make_env(cfg, render_mode) for _ in range(n)]
    if n == 1 and not cfg.step_beside_update:
        return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    return AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP, context="spawn")
