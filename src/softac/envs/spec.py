"""The env probed once into a spec: everything the rest of softac needs to know about a task.

The trainer opens one env, reads its spec, and passes the spec down (learner, replay, evaluation);
the checkpoint keeps it, so loading a policy (``softac eval``, ``export``, ``softac.load``) builds the
networks without opening an env. Modelled on Gymnasium's ``EnvSpec`` and TorchRL's specs.

What a task may declare, as attributes anywhere on its wrapper stack:

* ``frame_stacks``: leaves that are ``[S, ...]`` frame stacks sliding by one frame per step (the replay
  then stores each frame once);
* ``goal_spec()``: the goal contract of a goal-conditioned task (:mod:`softac.envs.goal`);
* ``episode_metrics``: a tuple of :class:`EpisodeMetric`, figures the task reports in the ``info`` of an
  episode's last step, averaged by evaluation and shown by tables and plots;
* ``reward_terms``: the names of the terms a shaped reward is the sum of, each step's values in
  ``info["reward_terms"]`` (a dict, name -> value). :class:`RewardTermSums` adds their sums over the episode to
  the info of its last step (``info["episode_reward_terms"]``), which the training logs record per episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch

from softac.schema import ConfigError
from softac.envs.goal import GOAL_KEYS, GoalSpec, goal_spec_of, has_goal_leaves


@dataclass(frozen=True)
class EpisodeMetric:
    """A figure a task reports at the end of an episode: ``info[info_key]``, averaged over episodes as ``name``."""

    info_key: str
    """The key in the ``info`` of the episode's last step."""
    name: str
    """The column in eval.csv and in comparison tables (e.g. ``success_rate``)."""
    label: str
    """What tables and plots call it (e.g. ``success``)."""
    percent: bool = False
    """A rate in [0, 1], shown as a percentage."""


# Gymnasium's (and SB3's) convention: a task that knows success says so in ``info["is_success"]``.
SUCCESS = EpisodeMetric("is_success", "success_rate", "success", percent=True)


@dataclass(frozen=True)
class EnvSpec:
    """What one env of a task looks like to the agent (after softac's wrappers)."""

    id: str
    observation_space: gym.spaces.Dict
    """The observation leaves, as the networks and the replay see them."""
    action_low: np.ndarray
    """The env's own action bounds; the policy acts in [-1, 1] and is mapped onto them (report 001's T(x, a, b))."""
    action_high: np.ndarray
    frame_stacks: tuple[str, ...] = ()
    metrics: tuple[EpisodeMetric, ...] = (SUCCESS,)
    goal: GoalSpec | None = field(default=None, compare=False)
    """The goal contract (functions, not saved in a checkpoint; HER needs it only while training)."""
    reward_terms: tuple[str, ...] = ()
    """The terms the task's reward is the sum of (``info["reward_terms"]``); empty for a reward of one piece."""

    @property
    def action_dim(self) -> int:
        return int(np.prod(self.action_low.shape))

    @property
    def action_space(self) -> gym.spaces.Box:
        """The env's own action space (bounds as the env takes them)."""
        return gym.spaces.Box(self.action_low, self.action_high, dtype=np.float32)

    @property
    def goal_keys(self) -> tuple[str, ...]:
        return GOAL_KEYS if has_goal_leaves(self.observation_space) else ()

    def to_action(self, normalized: np.ndarray) -> np.ndarray:
        """An action in [-1, 1] mapped onto the env's bounds (the inverse of the rescale the env wrapper does)."""
        a = np.clip(np.asarray(normalized, np.float32), -1.0, 1.0)
        return self.action_low + (a + 1.0) * (self.action_high - self.action_low) / 2.0

    def to_state(self) -> dict:
        """Plain data (tensors, strings, numbers) that ``torch.load(weights_only=True)`` reads back."""
        return {"id": self.id, "observation": {k: _box_state(s) for k, s in self.observation_space.spaces.items()},
                "action_low": torch.as_tensor(self.action_low), "action_high": torch.as_tensor(self.action_high),
                "frame_stacks": list(self.frame_stacks),
                "metrics": [[m.info_key, m.name, m.label, m.percent] for m in self.metrics],
                "reward_terms": list(self.reward_terms)}

    @classmethod
    def from_state(cls, state: dict) -> "EnvSpec":
        obs = gym.spaces.Dict({k: _box_from_state(s) for k, s in state["observation"].items()})
        return cls(state["id"], obs, state["action_low"].numpy(), state["action_high"].numpy(),
                   tuple(state["frame_stacks"]), tuple(EpisodeMetric(*m) for m in state["metrics"]),
                   reward_terms=tuple(state.get("reward_terms", ())))  # a checkpoint from before terms: none


def _box_state(space) -> dict:
    if not isinstance(space, gym.spaces.Box):
        raise ConfigError(f"observation leaf of type {type(space).__name__}: softac's networks read Box leaves "
                          f"(vectors, images, token grids); wrap the env to give Box observations")
    low, high = np.asarray(space.low), np.asarray(space.high)
    # Image bounds are one value repeated over thousands of pixels: keep a scalar where the bound is uniform.
    uniform = lambda b: b.flat[0].item() if b.size and np.all(b == b.flat[0]) else torch.as_tensor(b.copy())
    return {"shape": list(space.shape), "dtype": np.dtype(space.dtype).name, "low": uniform(low), "high": uniform(high)}


def _box_from_state(state: dict) -> gym.spaces.Box:
    bound = lambda b: b.numpy() if isinstance(b, torch.Tensor) else b
    return gym.spaces.Box(bound(state["low"]), bound(state["high"]), tuple(state["shape"]), np.dtype(state["dtype"]))


def _wrapper_attr(env: gym.Env, name: str):
    try:
        return env.get_wrapper_attr(name)
    except AttributeError:
        return None


def _own_action_bounds(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """The action bounds under softac's rescale to [-1, 1] (the env's own), else the outer ones."""
    node = env
    while isinstance(node, gym.Wrapper):
        if isinstance(node, gym.wrappers.RescaleAction):
            node = node.env
            break
        node = node.env
    else:
        node = env
    space = node.action_space
    return np.asarray(space.low, np.float32).copy(), np.asarray(space.high, np.float32).copy()


def probe(env: gym.Env, env_id: str) -> EnvSpec:
    """The spec of one env made by :func:`softac.envs.make_env`."""
    space = env.observation_space
    for key, leaf in space.spaces.items():
        try:
            _box_state(leaf)
        except ConfigError as e:
            raise ConfigError(f"env.id: {env_id}: leaf {key!r}: {e}") from None
    low, high = _own_action_bounds(env)
    frames = tuple(_wrapper_attr(env, "frame_stacks") or ())
    declared = _wrapper_attr(env, "episode_metrics")
    metrics = tuple(declared) if declared is not None else (SUCCESS,)
    goal = None
    if has_goal_leaves(space):
        try:
            goal = goal_spec_of(env)
        except ConfigError:
            goal = None  # a goal env without compute_reward: only hindsight replay needs the spec, and says so
    return EnvSpec(env_id, space, low, high, frames, metrics, goal, tuple(_wrapper_attr(env, "reward_terms") or ()))


class RewardTermSums(gym.Wrapper):
    """Sums a task's ``info["reward_terms"]`` over each episode into ``info["episode_reward_terms"]`` at its last
    step (terminated or truncated, a time limit inside this wrapper included), so logs record each term per episode
    without knowing the task."""

    def reset(self, *, seed=None, options=None):
        self._sums = dict.fromkeys(self.env.get_wrapper_attr("reward_terms"), 0.0)
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        for k, v in info.get("reward_terms", {}).items():
            self._sums[k] = self._sums.get(k, 0.0) + float(v)
        if terminated or truncated:
            info["episode_reward_terms"] = dict(self._sums)
        return obs, reward, terminated, truncated, info
