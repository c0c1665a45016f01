"""The goal-conditioned task interface: what hindsight replay needs to know about a goal env.

A goal env emits the leaves ``observation``, ``achieved_goal`` and ``desired_goal`` (Gymnasium-Robotics'
GoalEnv convention) and either exposes ``goal_spec() -> GoalSpec`` (softac's tasks) or a vectorised
``compute_reward(achieved, desired, info)`` (any GoalEnv), around which a spec is built.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import numpy as np
import torch

from softac.schema import ConfigError

GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


@dataclass(frozen=True)
class GoalSpec:
    """How a goal env scores a goal; every function maps ``[B, G]`` tensors to ``[B]``.

    The env's reward at a step must equal ``compute_reward(achieved, desired)`` plus a part that
    does not depend on the goal (a collision penalty), and its ``terminated`` must be
    ``is_success(achieved, desired)`` (when ``terminate_on_success``) or a goal-free event (a crash).
    """

    compute_reward: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
    is_success: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
    terminate_on_success: bool


def has_goal_leaves(obs_space: gym.spaces.Dict) -> bool:
    return all(key in obs_space.spaces for key in GOAL_KEYS)


def check_goal_leaves(obs_space: gym.spaces.Dict) -> None:
    missing = [key for key in GOAL_KEYS if key not in obs_space.spaces]
    if missing:
        raise ConfigError(f"buffer.her_strategy: hindsight replay needs the goal leaves {', '.join(GOAL_KEYS)}; "
                          f"the env lacks {', '.join(missing)} (its leaves: {', '.join(obs_space.spaces)})")


def goal_spec_of(env: gym.Env) -> GoalSpec:
    """The goal spec of a softac goal env; a goal env with only ``compute_reward`` gets one built around it."""
    try:
        return env.get_wrapper_attr("goal_spec")()
    except AttributeError:
        pass
    compute = getattr(env.unwrapped, "compute_reward", None)
    if compute is None:
        raise ConfigError(f"buffer.her_strategy: {env.spec.id if env.spec else env} has no compute_reward, so its "
                          f"rewards cannot be recomputed for new goals; use buffer.her_strategy=none")

    def reward(a: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        # A GoalEnv's compute_reward is vectorised over a leading batch axis (the GoalEnv contract).
        r = compute(a.cpu().numpy(), d.cpu().numpy(), {})
        return torch.as_tensor(np.asarray(r, dtype=np.float32), device=a.device).reshape(len(a))

    never = lambda a, d: torch.zeros(len(a), dtype=torch.bool, device=a.device)
    return GoalSpec(reward, never, terminate_on_success=False)
