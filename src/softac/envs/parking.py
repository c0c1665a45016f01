"""Goal-conditioned tasks: highway-env's parking (report 002) and a small point-reaching task for tests.

Both emit the goal-env leaves ``observation``, ``achieved_goal`` and ``desired_goal`` and expose
``goal_spec()``: the reward as a pure, vectorised function of (achieved, desired) goals, which is
what hindsight relabelling (``softac.buffers.her``) recomputes on a sampled batch.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
import torch

from softac.schema import ConfigError, bounded
from softac.envs.goal import GOAL_KEYS, GoalSpec  # noqa: F401  (GoalSpec re-exported for older imports)
from softac.envs.spec import SUCCESS, EpisodeMetric

if TYPE_CHECKING:
    from softac.envs.options import EnvConfig


@dataclass(frozen=True)
class ParkingConfig:
    walls: bool = True
    """Walls around the parking lot (highway-env's default); report 002 trains without them."""
    parked_vehicles: int = bounded(0, 0, 26)
    """Parked vehicles placed on random free spots (obstacles the ego car can crash into)."""
    episode_steps: int = bounded(100, 1)
    """Time limit in policy steps (report 002 uses 200)."""
    reward_weights: tuple[float, ...] = (1.0, 0.3, 0.0, 0.0, 0.02, 0.02)
    """Weights of the goal distance over (x, y, vx, vy, cos h, sin h): r = -(sum_i w_i |achieved_i - desired_i|)^p."""
    reward_p: float = bounded(0.5, 0.0, lo_open=True)
    """The exponent p of the weighted goal distance."""
    success_goal_reward: float = bounded(0.12, 0.0, lo_open=True)
    """Success (and termination) when the goal reward is above minus this."""
    collision_reward: float = -5.0
    """Reward added at a step where the ego car is crashed."""
    fast_simulation: bool = True
    """Skip highway-env's closest-lane search after every simulation step, whose result parking never reads:
    the episodes are identical and a step ~3x cheaper (0.65 -> 0.2 ms here). false: highway-env's own step."""


POINT_GOAL_ID = "softac/PointGoal-v0"
# highway-env reports a collision as info["crashed"]: an evaluation gives the share of its episodes that end crashed.
CRASHES = EpisodeMetric("crashed", "crash_rate", "crashes", percent=True)


# --------------------------------------------------------------------------- parking-v0
def parking_reward(achieved, desired, weights, p: float = 0.5):
    """highway-env's parking reward, batched: r = -(sum_i w_i |achieved_i - desired_i|)^p.

    Works on numpy arrays and on torch tensors of shape ``[..., 6]`` (x, y, vx, vy, cos h, sin h).
    """
    if isinstance(achieved, torch.Tensor):
        w = torch.as_tensor(weights, dtype=achieved.dtype, device=achieved.device)
        return -((achieved - desired).abs() @ w).pow(p)
    return -np.power(np.abs(np.asarray(achieved) - np.asarray(desired)) @ np.asarray(weights, dtype=np.float64), p)


def parking_goal_spec(cfg: ParkingConfig) -> GoalSpec:
    weights, p, threshold = tuple(cfg.reward_weights), cfg.reward_p, cfg.success_goal_reward
    reward = lambda a, d: parking_reward(a, d, weights, p)
    # highway-env: success is a goal reward above -success_goal_reward, and success ends the episode.
    return GoalSpec(reward, lambda a, d: reward(a, d) > -threshold, terminate_on_success=True)


class ParkingTask(gym.Wrapper):
    """float32 goal leaves, ``info["crashed"]`` and ``info["is_success"]`` as plain bools, and the goal spec."""

    # No frame-stack leaves; declared so that asking for them never fails inside an async worker.
    frame_stacks: tuple[str, ...] = ()
    episode_metrics = (SUCCESS, CRASHES)

    def __init__(self, env: gym.Env, cfg: ParkingConfig):
        super().__init__(env)
        self.cfg = cfg
        self.observation_space = gym.spaces.Dict(
            {k: gym.spaces.Box(-np.inf, np.inf, env.observation_space[k].shape, np.float32) for k in GOAL_KEYS})

    def _obs(self, obs: dict) -> dict:
        return {k: np.asarray(obs[k], dtype=np.float32) for k in GOAL_KEYS}

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        fast_goal_observations(self.env.unwrapped)  # highway-env rebuilds its observation types on reset
        if self.cfg.fast_simulation:
            skip_lane_tracking(self.env.unwrapped)  # ... and its vehicles
        return self._obs(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["crashed"] = bool(info.get("crashed", False))
        info["is_success"] = bool(info.get("is_success", False))
        return self._obs(obs), float(reward), bool(terminated), bool(truncated), info

    def goal_spec(self) -> GoalSpec:
        return parking_goal_spec(self.cfg)

    def render(self):
        # highway-env stops drawing when SDL_VIDEODRIVER is "dummy" (how softac renders without a display);
        # its frames are drawn on an off-screen surface, so the viewer is switched back on.
        frame = self.env.render()
        viewer = getattr(self.env.unwrapped, "viewer", None)
        if viewer is not None and not viewer.enabled:
            viewer.enabled = True
            frame = self.env.render()
        return frame


def fast_goal_observations(core) -> None:
    """Give the env's KinematicsGoal observations an ``observe`` that builds its arrays without pandas.

    highway-env's ``KinematicsGoalObservation.observe`` makes two one-row DataFrames per call, and a
    parking step calls it four times (observation, reward, termination, info): about 90 % of a step.
    This one picks the same ``to_dict()`` features into numpy arrays, so the values are identical.
    """
    from highway_env.envs.common.observation import KinematicsGoalObservation

    for name in ("observation_type", "observation_type_parking"):
        obs_type = getattr(core, name, None)
        if type(obs_type) is KinematicsGoalObservation:
            obs_type.observe = _goal_observe(obs_type)


# The ego features read straight from the vehicle: the same properties ``Vehicle.to_dict`` reads, without
# the lane offsets it also computes (which need the vehicle's lane, see ``skip_lane_tracking``).
_EGO_FEATURES = {"presence": lambda v: 1, "x": lambda v: v.position[0], "y": lambda v: v.position[1],
                 "vx": lambda v: v.velocity[0], "vy": lambda v: v.velocity[1], "heading": lambda v: v.heading,
                 "cos_h": lambda v: v.direction[0], "sin_h": lambda v: v.direction[1]}


def _goal_observe(obs_type):
    features, scales = list(obs_type.features), obs_type.scales
    direct = all(f in _EGO_FEATURES for f in features)

    def observe() -> OrderedDict:
        vehicle = obs_type.observer_vehicle
        if not vehicle:
            zeros = np.zeros(len(features))
            return OrderedDict([(k, zeros.copy()) for k in ("observation", "achieved_goal", "desired_goal")])
        goal = vehicle.goal.to_dict()
        if direct:
            ego = np.array([_EGO_FEATURES[f](vehicle) for f in features], dtype=np.float64) / scales
        else:
            d = vehicle.to_dict()
            ego = np.array([d[f] for f in features], dtype=np.float64) / scales
        goal = np.array([goal[f] for f in features], dtype=np.float64) / scales
        return OrderedDict([("observation", ego), ("achieved_goal", ego.copy()), ("desired_goal", goal)])

    return observe


def skip_lane_tracking(core) -> None:
    """Stop highway-env's vehicles from searching for their closest lane after every simulation step.

    ``Vehicle.on_state_update`` scans every lane of the road network (each parking spot is a lane) at each
    of a policy step's simulation steps: over half of a parking step. Parking never reads the result: the
    observation (``_goal_observe`` above), reward, success and collisions depend on positions and headings
    only. ``tests/test_parking.py`` checks that whole episodes are identical with and without it.
    """
    road = getattr(core, "road", None)
    if road is None or road.record_history:
        return
    for vehicle in road.vehicles:
        vehicle.on_state_update = _no_op


def _no_op() -> None:
    return None


def highway_config(cfg: ParkingConfig) -> dict:
    """The highway-env ``config`` dict of a :class:`ParkingConfig`."""
    if len(cfg.reward_weights) != 6:
        raise ConfigError(f"env.parking.reward_weights: expected 6 weights (x, y, vx, vy, cos h, sin h), "
                          f"got {len(cfg.reward_weights)}")
    return {"add_walls": cfg.walls, "vehicles_count": cfg.parked_vehicles,
            "reward_weights": list(cfg.reward_weights), "success_goal_reward": cfg.success_goal_reward,
            "collision_reward": cfg.collision_reward,
            # The time limit is counted in policy steps by gymnasium's TimeLimit, not in highway-env's seconds.
            "duration": 1e9}


def make_parking(cfg: EnvConfig, render_mode: str | None = None) -> gym.Env:
    """highway-env's parking env with the options of ``cfg.parking``."""
    try:
        import highway_env  # noqa: F401  (registers parking-v0 and its variants)
    except ImportError:
        raise ConfigError(f"env.id: {cfg.id} needs highway-env: pip install highway-env") from None
    if cfg.id != "parking-v0":
        raise ConfigError(f"env.id: {cfg.id!r} is not a softac parking task; use parking-v0 and choose the variant "
                          f"with env.parking.* (walls, parked_vehicles, episode_steps, reward weights)")
    if cfg.max_episode_steps is not None:
        raise ConfigError("env.max_episode_steps: parking counts its time limit in env.parking.episode_steps; set that")
    if "config" in cfg.kwargs:
        raise ConfigError("env.kwargs.config: parking options are env.parking.* keys (softac keys lists them)")
    try:
        config = {**highway_config(cfg.parking), "offscreen_rendering": render_mode is not None}
        env = gym.make(cfg.id, render_mode=render_mode, config=config, **cfg.kwargs)
    except TypeError as e:
        raise ConfigError(f"env.kwargs: {cfg.id} refused them: {e}") from None
    env = gym.wrappers.TimeLimit(env, cfg.parking.episode_steps)
    env = ParkingTask(env, cfg.parking)
    return env


# --------------------------------------------------------------------------- a fast goal task for tests
class PointGoalEnv(gym.Env):
    """A point in the square [-1, 1]^2 that must reach a random goal: the smallest goal task worth learning.

    Action: a velocity in [-1, 1]^2, scaled by ``step_size``. Reward -1 per step until the point is
    within ``radius`` of the goal, 0 then (the step ends the episode). Sparse on purpose: random
    exploration rarely succeeds, hindsight relabelling makes it learnable in a few thousand steps.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    frame_stacks: tuple[str, ...] = ()  # no frame-stack leaves (see ParkingTask)

    def __init__(self, radius: float = 0.1, step_size: float = 0.1, render_mode: str | None = None):
        self.radius, self.step_size, self.render_mode = radius, step_size, render_mode
        box = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = gym.spaces.Dict({k: box for k in GOAL_KEYS})
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _obs(self) -> dict:
        return {"observation": self.pos.copy(), "achieved_goal": self.pos.copy(), "desired_goal": self.goal.copy()}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        self.goal = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return self._obs(), {}

    def step(self, action):
        self.pos = np.clip(self.pos + self.step_size * np.clip(action, -1, 1), -1, 1).astype(np.float32)
        success = bool(np.linalg.norm(self.pos - self.goal) <= self.radius)
        return self._obs(), 0.0 if success else -1.0, success, False, {"is_success": success}

    def goal_spec(self) -> GoalSpec:
        r = self.radius
        near = lambda a, d: torch.linalg.vector_norm(a - d, dim=-1) <= r
        return GoalSpec(lambda a, d: near(a, d).float() - 1.0, near, terminate_on_success=True)

    def render(self):
        size = 128
        img = np.full((size, size, 3), 255, np.uint8)
        for p, color in ((self.goal, (0, 160, 0)), (self.pos, (200, 0, 0))):
            x, y = ((np.asarray(p) + 1) / 2 * (size - 1)).astype(int)
            img[max(y - 4, 0):y + 5, max(x - 4, 0):x + 5] = color
        return img


if POINT_GOAL_ID not in gym.registry:
    gym.register(POINT_GOAL_ID, entry_point=PointGoalEnv, max_episode_steps=30)
