"""Trackmania through tmrl (report 000's game): tmrl's full-image observations mapped to softac's leaves.

tmrl's Gymnasium env (``tmrl.get_environment()``, the "full" TM2020 interface) observes a tuple
``(speed[1], gear[1], rpm[1], images[4, H, W], act_1[3], ..., act_k[3])``: the last grayscale
screenshots, newest last, then rtgym's buffer of the previous actions; its actions are
``[gas, brake, steer]`` in [-1, 1] (gas and brake act when > 0). This adapter gives the same leaves
and action meaning as ``softac/Racing-v0``, so the same presets run on the game:

* ``image``: uint8 ``[4, H, W]``, the screenshots; ``state``: float32 ``[speed / 100, gear / 6,
  rpm / 10000, previous actions...]`` (the critic's privileged leaf in asymmetric SAC).
* actions ``(steer, gas, brake)`` with steer in [-1, 1] and gas, brake in [0, 1] (CarRacing's order).

The game runs in real time (rtgym keeps the step period), so training is only as fast as the game,
and there is one game: softac's evaluation opens a second env, so keep ``run.eval_every`` large
(the final evaluation still needs tmrl to hand out the env again; untested here without the game).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

ENV_ID = "softac/Trackmania-v0"
INSTALL = ("softac/Trackmania-v0 needs tmrl and TrackMania 2020 with OpenPlanet: `pip install tmrl`, then "
           "`python -m tmrl --install` and tmrl's getting-started guide (Windows, the game running)")
STATE_SCALE = np.array([1 / 100.0, 1 / 6.0, 1 / 10000.0], np.float32)  # speed (km/h), gear, rpm


def leaves_from_tmrl(obs) -> dict:
    """tmrl's ``(speed, gear, rpm, images, *previous_actions)`` -> ``{"image", "state"}``."""
    if not isinstance(obs, (tuple, list)) or len(obs) < 4:
        raise ValueError(f"expected tmrl's full observation (speed, gear, rpm, images, actions...), got {type(obs).__name__}"
                         f" of length {len(obs) if hasattr(obs, '__len__') else '?'}")
    speed, gear, rpm, images, *actions = obs
    images = np.asarray(images)
    if images.ndim == 4:  # colour screenshots [S, H, W, 3]: the frames are grayscale here
        images = images @ np.array([0.299, 0.587, 0.114])
    if images.ndim != 3:
        raise ValueError(f"expected tmrl images of shape [S, H, W] (grayscale) or [S, H, W, 3], got {images.shape}")
    scalars = np.concatenate([np.ravel(speed), np.ravel(gear), np.ravel(rpm)]).astype(np.float32) * STATE_SCALE
    previous = [np.ravel(np.asarray(a, np.float32)) for a in actions]
    return {"image": np.clip(np.rint(images), 0, 255).astype(np.uint8),
            "state": np.concatenate([scalars, *previous]).astype(np.float32)}


def action_to_tmrl(action) -> np.ndarray:
    """softac's ``(steer, gas, brake)`` (gas, brake in [0, 1]) -> tmrl's ``[gas, brake, steer]`` in [-1, 1]."""
    steer, gas, brake = np.asarray(action, np.float32)
    return np.array([np.clip(gas, 0, 1), np.clip(brake, 0, 1), np.clip(steer, -1, 1)], np.float32)


class TrackmaniaAdapter(gym.Env):
    """Any env with tmrl's full-image observation tuple, seen through softac's leaves and actions."""

    metadata = {"render_modes": []}
    frame_stacks = ("image",)  # tmrl's screenshot history slides by one per step and is padded at reset

    def __init__(self, tmrl_env: gym.Env):
        self.env = tmrl_env
        space = tmrl_env.observation_space
        subs = list(space.spaces) if isinstance(space, spaces.Tuple) else None
        if subs is None or len(subs) < 4:
            raise ValueError(f"{ENV_ID}: tmrl's env must observe the full-image tuple (speed, gear, rpm, images, ...); "
                             f"set tmrl's config.json ENV.RTGYM_INTERFACE to TM20FULL, got {space}")
        img = subs[3].shape
        h, w = (img[1], img[2])
        n_state = 3 + sum(int(np.prod(s.shape)) for s in subs[4:])
        self.observation_space = spaces.Dict({
            "image": spaces.Box(0, 255, (img[0], h, w), np.uint8),
            "state": spaces.Box(-np.inf, np.inf, (n_state,), np.float32),
        })
        self.action_space = spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32))

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        return leaves_from_tmrl(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action_to_tmrl(action))
        return leaves_from_tmrl(obs), float(reward), bool(terminated), bool(truncated), info

    def close(self):
        self.env.close()


def make_trackmania(**kwargs) -> gym.Env:
    """tmrl's environment (as tmrl's own config.json sets it up), adapted; one line when tmrl or the game is missing."""
    if kwargs:
        raise ValueError(f"{ENV_ID} takes no env.kwargs (tmrl's own config.json sets up the game, its frames and "
                         f"action buffer); got {', '.join(kwargs)}: set env.kwargs={{}}")
    try:
        from tmrl import get_environment
    except ImportError:
        raise gym.error.DependencyNotInstalled(INSTALL) from None
    try:
        env = get_environment()
    except Exception as e:  # noqa: BLE001 - tmrl fails in many ways without the game; all get the same line
        raise gym.error.DependencyNotInstalled(f"{INSTALL} (tmrl said: {str(e).splitlines()[0][:120] if str(e) else type(e).__name__})") from None
    return TrackmaniaAdapter(env)


def register() -> None:
    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point=make_trackmania, disable_env_checker=True, order_enforce=False)
