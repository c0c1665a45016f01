"""Report 001's 3D biped (§3.2) on MuJoCo: a 10-joint robot that walks to a flag, with its nine-term shaped reward.

The model (``assets/biped3d.xml``) is a free-floating pelvis carrying a rigid upper body and two legs of five
hinges each: hip roll (x), yaw (z) and pitch (y), knee, ankle, with the limits of :data:`JOINTS`; 27 kg in all.
Each hinge is driven by a position servo: the action is the target angle of every joint in [-1, 1], mapped to the
joint's limits [a, b] by report 001's T(x, a, b) = a + (x + 1)(b - a)/2 (eq. 3). A flag that nothing touches
stands at a random distance and bearing from the pelvis at every reset and after every flag reached.

Observation leaves (report 001: joints, orientation, speeds, the target's relative position, foot contacts):

* ``joint_pos`` [10]: joint angles mapped to [-1, 1] by the inverse of T (the action's own scale; a joint pushed past
  its soft limit reads a little beyond), order of JOINTS;
* ``joint_vel`` [10]: joint angular velocities (rad/s);
* ``orientation`` [3]: the world's up axis in the pelvis frame (roll and pitch; (0, 0, 1) standing upright);
* ``height`` [1]: pelvis height above the floor (m);
* ``linear_velocity`` [3], ``angular_velocity`` [3]: the pelvis's, in its own frame (m/s, rad/s);
* ``flag`` [3]: horizontal distance to the flag (m), sine and cosine of its bearing from the pelvis heading;
* ``foot_contact`` [2]: 1 where the left / right sole's touch sensor reads over 1 N, else 0.

Reward: the nine terms of report 001 (``TERMS``), each a weight of :class:`softac.envs.tasks.Biped3DConfig` times a
feature of the step; ``info["reward_terms"]`` holds each term's value and they sum to the reward. The robot is
fallen while its pelvis is below ``fall_height``; the episode ends at a fall only with ``terminate_on_fall``, at a
reached flag only with ``after_reach: end``, and is otherwise truncated after ``episode_steps``.
``info["is_success"]``: at least one flag reached; ``info["flags_reached"]``: how many.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from softac.envs.tasks import Biped3DConfig
from softac.schema import ConfigError

if TYPE_CHECKING:
    from softac.envs.options import EnvConfig
from softac.envs.spec import SUCCESS, EpisodeMetric

# Off-screen rendering without a display: MuJoCo picks its OpenGL backend when first imported, and its default
# (GLFW) needs a window system. EGL renders headless on a GPU or on Mesa; MUJOCO_GL set by the user wins.
if "mujoco" not in sys.modules and not os.environ.get("MUJOCO_GL") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"
import mujoco  # noqa: E402

ENV_ID = "softac/Biped3D-v0"
MODEL = Path(__file__).resolve().parent / "assets" / "biped3d.xml"

JOINTS = (("left_hip_x", -25, 45), ("left_hip_z", -30, 30), ("left_hip_y", -100, 30), ("left_knee", 0, 140),
          ("left_ankle", -40, 40),
          ("right_hip_x", -45, 25), ("right_hip_z", -30, 30), ("right_hip_y", -100, 30), ("right_knee", 0, 140),
          ("right_ankle", -40, 40))
"""The actuated hinges, in action order, with their limits in degrees. Axes: x forward, y left, z up; hip pitch
and knee are positive backwards (a negative hip pitch lifts the thigh forward, a positive knee bends the knee),
a positive ankle points the toes down, a positive hip roll lifts the leg to the left."""

TERMS = ("progress", "speed", "fall", "fallen", "get_up_try", "get_up", "feet_contact", "approach", "reach")
"""Report 001's reward terms, in its order: distance travelled in the last step, speed, falling, being fallen,
trying to get up, getting up, feet on the ground, approaching the flag, reaching it."""

STANDING_HEIGHT = 0.96  # pelvis height with straight legs and the soles on the floor
CONTACT_FORCE = 1.0  # N on a sole's touch sensor that counts as contact
FLAGS_REACHED = EpisodeMetric("flags_reached", "flags_reached", "flags reached")


def T(x, a, b):
    """Report 001's eq. 3: x in [-1, 1] mapped linearly onto [a, b] (T(-1) = a, T(1) = b)."""
    return a + (np.asarray(x) + 1.0) * (np.asarray(b) - np.asarray(a)) / 2.0


def T_inverse(y, a, b):
    """The inverse of :func:`T`: a value in [a, b] mapped onto [-1, 1]."""
    return 2.0 * (np.asarray(y) - np.asarray(a)) / (np.asarray(b) - np.asarray(a)) - 1.0


def _wrap_angle(x: float) -> float:
    return (x + math.pi) % (2 * math.pi) - math.pi


class Biped3DEnv(gym.Env):
    """The 3D biped and its flag; options as :class:`softac.envs.tasks.Biped3DConfig` (``env.biped3d.*``)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    frame_stacks: tuple[str, ...] = ()
    episode_metrics = (SUCCESS, FLAGS_REACHED)
    reward_terms = TERMS

    def __init__(self, frame_skip: int = 5, terminate_on_fall: bool = False, fall_height: float = 0.55,
                 flag_distance=(5.0, 10.0), flag_bearing: float = 90.0, reach_radius: float = 0.5,
                 after_reach: str = "move", target_speed: float = 1.0, reset_noise: float = 0.02,
                 weights: dict | None = None, render_mode: str | None = None, render_size=(480, 640)):
        lo, hi = (float(v) for v in flag_distance)
        if not 1.0 <= lo <= hi:
            raise ValueError(f"{ENV_ID}: flag_distance must be [min, max] with 1 <= min <= max, got {flag_distance!r}")
        if after_reach not in ("move", "end"):
            raise ValueError(f"{ENV_ID}: after_reach must be 'move' or 'end', got {after_reach!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"{ENV_ID}: render_mode must be None or 'rgb_array', got {render_mode!r}")
        unknown = set(weights or {}) - set(TERMS)
        if unknown:
            raise ValueError(f"{ENV_ID}: unknown reward terms {sorted(unknown)}; the terms are {', '.join(TERMS)}")
        self.frame_skip, self.terminate_on_fall, self.fall_height = int(frame_skip), terminate_on_fall, fall_height
        self.flag_distance, self.flag_bearing = (lo, hi), math.radians(flag_bearing)
        self.reach_radius, self.after_reach, self.target_speed = reach_radius, after_reach, target_speed
        self.reset_noise, self.render_mode, self.render_size = reset_noise, render_mode, tuple(render_size)
        self.weights = {**DEFAULT_WEIGHTS, **(weights or {})}

        self.model = mujoco.MjModel.from_xml_path(str(MODEL))
        self.data = mujoco.MjData(self.model)
        self.dt = self.model.opt.timestep * self.frame_skip
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.dt))}
        joint_ids = [self.model.joint(name).id for name, _, _ in JOINTS]
        self._qpos_index = np.array([self.model.jnt_qposadr[j] for j in joint_ids])
        self._qvel_index = np.array([self.model.jnt_dofadr[j] for j in joint_ids])
        self._low, self._high = self.model.jnt_range[joint_ids].T.copy()
        self._flag_mocap = self.model.body_mocapid[self.model.body("flag").id]
        self._touch = [self.model.sensor_adr[self.model.sensor(f"{side}_foot_touch").id] for side in ("left", "right")]
        self._renderer = None
        self._rot = np.zeros(9)
        # Views of MjData's arrays, fetched once: each attribute access builds a new numpy view, and a step reads
        # them a dozen times (their memory stays MjData's, across resets too).
        self._qpos, self._qvel, self._ctrl = self.data.qpos, self.data.qvel, self.data.ctrl
        self._sensors, self._mocap_pos = self.data.sensordata, self.data.mocap_pos
        self._span = self._high - self._low

        n = len(JOINTS)
        box = lambda shape, lo=-np.inf, hi=np.inf: spaces.Box(lo, hi, shape, np.float32)
        self.observation_space = spaces.Dict({
            # T^-1 gives -1 and 1 at the limits; MuJoCo's limits are soft, and a hard fall carries a joint a little past
            # them, so the box is unbounded (as Gymnasium's MuJoCo tasks declare theirs)
            "joint_pos": box((n,)), "joint_vel": box((n,)),
            "orientation": box((3,), -1.0, 1.0), "height": box((1,)),
            "linear_velocity": box((3,)), "angular_velocity": box((3,)),
            "flag": box((3,)), "foot_contact": box((2,), 0.0, 1.0),
        })
        self.action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)

    # ------------------------------------------------------------------ state
    def _rotation(self) -> np.ndarray:
        """The pelvis's rotation (pelvis frame to world), from its quaternion: valid right after mj_step."""
        mujoco.mju_quat2Mat(self._rot, self._qpos[3:7])
        return self._rot.reshape(3, 3)

    def _flag_polar(self, rot: np.ndarray) -> tuple[float, float]:
        """Horizontal distance and bearing (rad, from the pelvis heading) of the flag."""
        flag, q = self._mocap_pos[self._flag_mocap], self._qpos
        dx, dy = float(flag[0] - q[0]), float(flag[1] - q[1])
        heading = math.atan2(rot[1, 0], rot[0, 0])
        return math.hypot(dx, dy), _wrap_angle(math.atan2(dy, dx) - heading)

    def _place_flag(self) -> None:
        """A new flag at a random distance and bearing from the pelvis (at least 1 m away: never inside it)."""
        rot = self._rotation()
        heading = math.atan2(rot[1, 0], rot[0, 0])
        r = self.np_random.uniform(*self.flag_distance)
        bearing = heading + self.np_random.uniform(-self.flag_bearing, self.flag_bearing)
        self.data.mocap_pos[self._flag_mocap] = (self.data.qpos[0] + r * math.cos(bearing),
                                                 self.data.qpos[1] + r * math.sin(bearing), 0.0)

    def _contacts(self) -> np.ndarray:
        return (self._sensors[self._touch] > CONTACT_FORCE).astype(np.float32)

    def _obs(self, rot: np.ndarray, distance: float, bearing: float, contacts: np.ndarray) -> dict:
        q, v = self._qpos, self._qvel
        return {
            "joint_pos": (2.0 * (q[self._qpos_index] - self._low) / self._span - 1.0).astype(np.float32),  # T^-1
            "joint_vel": v[self._qvel_index].astype(np.float32),
            "orientation": rot[2].astype(np.float32),  # row 2 of pelvis-to-world: world z in the pelvis frame
            "height": np.array([q[2]], np.float32),
            "linear_velocity": (rot.T @ v[:3]).astype(np.float32),
            "angular_velocity": v[3:6].astype(np.float32),  # a free joint's is in the body frame
            "flag": np.array([distance, math.sin(bearing), math.cos(bearing)], np.float32),
            "foot_contact": contacts,
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        noise = self.reset_noise
        q = self.data.qpos
        q[2] = STANDING_HEIGHT + 0.002
        q[self._qpos_index] = np.clip(self.np_random.uniform(-noise, noise, len(JOINTS)), self._low, self._high)
        self.data.qvel[self._qvel_index] = self.np_random.uniform(-noise, noise, len(JOINTS))
        self.data.ctrl[:] = q[self._qpos_index]
        self._place_flag()
        mujoco.mj_forward(self.model, self.data)
        rot = self._rotation()
        self._distance, bearing = self._flag_polar(rot)
        self._fallen = False
        self._best_height = float(q[2])
        self._flags = 0
        return self._obs(rot, self._distance, bearing, self._contacts()), {"flags_reached": 0, "is_success": False}

    # ------------------------------------------------------------------ step
    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (len(JOINTS),) or not np.isfinite(a).all():
            raise ValueError(f"{ENV_ID}: action must be {len(JOINTS)} finite numbers in [-1, 1], got {action!r}")
        q, v = self._qpos, self._qvel
        rot = self._rotation()
        # The heading: the pelvis's forward axis on the floor.
        fx, fy = float(rot[0, 0]), float(rot[1, 0])
        norm = max(math.hypot(fx, fy), 1e-9)
        fx, fy = fx / norm, fy / norm
        x_before, y_before, height_before = float(q[0]), float(q[1]), float(q[2])
        self._ctrl[:] = T(np.clip(a, -1.0, 1.0), self._low, self._high)
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)

        rot = self._rotation()
        height = float(q[2])
        distance, bearing = self._flag_polar(rot)
        contacts = self._contacts()
        was_fallen, fallen = self._fallen, height < self.fall_height
        features = self.step_features(
            travelled=(float(q[0]) - x_before) * fx + (float(q[1]) - y_before) * fy,
            forward_speed=float(v[0]) * fx + float(v[1]) * fy,
            height_before=height_before, height=height, was_fallen=was_fallen, fallen=fallen,
            contacts=float(contacts[0] + contacts[1]) / 2, approach=self._distance - distance,
            reached=distance < self.reach_radius)
        terms = {k: self.weights[k] * features[k] for k in TERMS}
        reward = float(sum(terms.values()))
        self._fallen = fallen

        terminated = bool(fallen and self.terminate_on_fall)
        if features["reach"]:
            self._flags += 1
            if self.after_reach == "end":
                terminated = True
            else:
                self._place_flag()
                distance, bearing = self._flag_polar(rot)
        self._distance = distance
        info = {"reward_terms": terms, "fallen": fallen, "flags_reached": self._flags, "is_success": self._flags > 0}
        return self._obs(rot, distance, bearing, contacts), reward, terminated, False, info

    def step_features(self, travelled: float, forward_speed: float, height_before: float, height: float,
                      was_fallen: bool, fallen: bool, contacts: float, approach: float, reached: bool) -> dict:
        """The unweighted feature of each term for one step (the reward is sum_k weight_k * feature_k).

        ``travelled``: metres along the heading since the last step; ``forward_speed``: m/s along the heading;
        ``contacts``: share of feet touching the ground; ``approach``: metres the flag came closer. Reads and
        updates the best height since the last fall, which bounds what trying to get up can earn.
        """
        if fallen and not was_fallen:
            self._best_height = height
        gained = 0.0
        if fallen:
            best = min(max(self._best_height, height), self.fall_height)
            gained, self._best_height = max(best - self._best_height, 0.0), max(self._best_height, best)
        upright = not fallen
        return {
            "progress": travelled if upright else 0.0,
            "speed": min(max(forward_speed / self.target_speed, -1.0), 1.0) if upright else 0.0,
            "fall": float(fallen and not was_fallen),
            "fallen": float(fallen),
            "get_up_try": gained,
            "get_up": float(was_fallen and not fallen),
            "feet_contact": contacts if upright else 0.0,
            "approach": approach,
            "reach": float(reached),
        }

    # ------------------------------------------------------------------ rendering
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = _renderer(self.model, *self.render_size)
        self._renderer.update_scene(self.data, camera="track")
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


DEFAULT_WEIGHTS = {k: getattr(Biped3DConfig(), f"{k}_weight") for k in TERMS}
"""The weights of :class:`softac.envs.tasks.Biped3DConfig` (``<term>_weight``) for an env made without a config."""


def _renderer(model, height: int, width: int):
    """MuJoCo's off-screen renderer, or one line saying which OpenGL backend is missing and how to get one."""
    backend = os.environ.get("MUJOCO_GL", "glfw")
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ConfigError(
            f"rendering {ENV_ID} needs an OpenGL backend and MUJOCO_GL={backend} failed ({why}); set MUJOCO_GL=egl "
            f"(libEGL: a GPU driver or Mesa, e.g. apt install libegl1) or MUJOCO_GL=osmesa (apt install "
            f"libosmesa6)") from None


def make_task(cfg: EnvConfig, render_mode: str | None = None) -> gym.Env:
    """softac/Biped3D-v0 with the options of ``cfg.biped3d``, made by ``gymnasium.make`` as its registration says."""
    o = cfg.biped3d
    if cfg.kwargs:
        raise ConfigError(f"env.kwargs: {ENV_ID} takes its options as env.biped3d.* keys (softac keys lists them), "
                          f"not as env.kwargs ({', '.join(map(str, cfg.kwargs))})")
    if cfg.max_episode_steps is not None:
        raise ConfigError(f"env.max_episode_steps: {ENV_ID} counts its time limit in env.biped3d.episode_steps; "
                          f"set that")
    if len(o.flag_distance) != 2 or o.flag_distance[0] > o.flag_distance[1]:
        raise ConfigError(f"env.biped3d.flag_distance: {list(o.flag_distance)} is not a range; valid: [min, max] "
                          f"with 1 <= min <= max (metres)")
    weights = {k: getattr(o, f"{k}_weight") for k in TERMS}
    return gym.make(ENV_ID, max_episode_steps=o.episode_steps, frame_skip=o.frame_skip,
                    terminate_on_fall=o.terminate_on_fall, fall_height=o.fall_height,
                    flag_distance=tuple(o.flag_distance), flag_bearing=o.flag_bearing, reach_radius=o.reach_radius,
                    after_reach=o.after_reach, target_speed=o.target_speed, reset_noise=o.reset_noise,
                    weights=weights, render_mode=render_mode)

