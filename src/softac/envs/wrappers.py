"""Wrappers that turn any Gymnasium env into softac's shape: dict leaves, actions in [-1, 1]."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import gymnasium as gym
import numpy as np
import torch

from softac.envs.spec import SUCCESS
from softac.schema import bounded


UNENDING_STEPS = 100_000
"""Steps after which an episode of an env with no time limit (no ``TimeLimit``, no ``max_episode_steps`` in its
spec, no ``env.max_episode_steps``) is taken never to end: training, evaluation, videos and tests would wait for it
for ever, so :class:`UnendingEpisode` stops them with a line naming ``env.max_episode_steps``."""


def has_time_limit(env: gym.Env) -> bool:
    """Whether ``env`` truncates its episodes by itself: a ``TimeLimit`` among its wrappers, or a spec's limit."""
    e = env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, gym.wrappers.TimeLimit):
            return True
        e = e.env
    return env.spec is not None and env.spec.max_episode_steps is not None


class UnendingEpisode(gym.Wrapper):
    """Around an env with no time limit: an episode still running after ``limit`` steps is a one-line error naming
    the fix (``env.max_episode_steps``) instead of a run, evaluation or video that waits for ever. An env that ends
    its episodes itself (terminated or truncated) never meets it."""

    def __init__(self, env: gym.Env, name: str, limit: int | None = None):
        super().__init__(env)
        self.name, self.limit, self.t = name, UNENDING_STEPS if limit is None else limit, 0

    def reset(self, **kwargs):
        self.t = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        out = self.env.step(action)
        self.t += 1
        if self.t >= self.limit and not (out[2] or out[3]):
            from softac.schema import ConfigError

            raise ConfigError(f"env: an episode of {self.name} has run {self.t:,} steps without ending, and the env "
                              f"has no time limit; set env.max_episode_steps=N (in Python: env={{'max_episode_steps': "
                              f"N}}, or wrap it in gymnasium.wrappers.TimeLimit)")
        return out


class DictObs(gym.ObservationWrapper):
    """A plain (non-dict) observation becomes the single leaf ``{"obs": x}``; dict observations pass through."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = gym.spaces.Dict({"obs": env.observation_space})

    def observation(self, observation):
        return {"obs": observation}


@dataclass(frozen=True)
class BipedalConfig:
    """BipedalWalker's options (report 003): ``env.bipedal.*``, for BipedalWalker-v3 and BipedalWalkerHardcore-v3."""

    refined_reward: bool = False
    """Report 003's refined reward for training: a fall gives -10, every other reward is x10 (evaluations report
    the env's own reward)."""
    terrain: Literal["random", "fixed"] = "random"
    """A new random terrain each episode, or one fixed terrain (report 003)."""
    terrain_seed: int = bounded(0, 0)
    """The seed k of the fixed terrain when ``terrain: fixed``."""



class BipedalWalkerTask(gym.Wrapper):
    """Report 003's BipedalWalker options, and its success flag.

    * ``info["is_success"]`` at the end of an episode: the walker reached the end of the terrain without falling.
    * ``refined_reward``: a fall gives -10 instead of -100 and every other reward is multiplied by 10.
    * ``terrain="fixed"``: every episode resets with seed ``terrain_seed``, so the terrain never changes;
      ``"random"`` leaves the env's own generator, so each episode has a new terrain.
    """

    episode_metrics = (SUCCESS,)

    def __init__(self, env: gym.Env, refined_reward: bool = False, terrain: str = "random", terrain_seed: int = 0):
        super().__init__(env)
        from gymnasium.envs.box2d import bipedal_walker as bw

        self._end_x = (bw.TERRAIN_LENGTH - bw.TERRAIN_GRASS) * bw.TERRAIN_STEP
        self.refined_reward, self.terrain, self.terrain_seed = refined_reward, terrain, terrain_seed

    def reset(self, *, seed=None, options=None):
        if self.terrain == "fixed":
            seed = self.terrain_seed
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        core = self.env.unwrapped
        fell = bool(core.game_over or core.hull.position[0] < 0)
        if self.refined_reward:
            reward = -10.0 if fell else 10.0 * float(reward)
        if terminated or truncated:
            info["is_success"] = bool(not fell and core.hull.position[0] > self._end_x)
        return obs, reward, terminated, truncated, info


class Replayable(gym.Wrapper):
    """Remembers how the current episode began (RNG state, reset arguments) and its actions.

    The physics state of Box2D or MuJoCo cannot be saved, but it is a deterministic function of
    those, so a checkpoint keeps them and a resumed run rebuilds the exact env state by replaying
    the episode (``restore``). This is what lets ``--resume`` continue as the uninterrupted run would.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._start: dict = {}
        self._actions: list = []

    def reset(self, *, seed=None, options=None):
        self._start = {"rng": self.env.unwrapped.np_random.bit_generator.state, "seed": seed}
        self._actions = []
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        self._actions.append(np.array(action, copy=True))
        return self.env.step(action)

    def episode_state(self) -> dict:
        acts = torch.as_tensor(np.stack(self._actions)) if self._actions else torch.zeros(0)
        return {"start": self._start, "actions": acts}

    def restore_pending(self):
        """``restore`` with the state set beforehand as ``_pending`` (how an async vector env passes it)."""
        return self.restore(self._pending)

    def restore(self, state: dict):
        """Rebuild the env state saved by :meth:`episode_state`; returns the current observation."""
        start = state["start"]
        gen = np.random.Generator(np.random.PCG64())
        gen.bit_generator.state = start["rng"]
        self.env.unwrapped.np_random = gen
        obs, _ = self.reset(seed=start["seed"])
        for a in state["actions"].numpy():
            obs, *_ = self.step(a)
        return obs
