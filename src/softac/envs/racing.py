"""Racing from pixels: CarRacing-v3's car physics and tracks, rendered only as the agent sees them.

CarRacing-v3 spends almost all its time drawing a 600x400 picture with pygame and scaling it
down to 96x96. Here the track is rasterised once per episode into a grayscale top-down map, and
each step samples the agent's view from it (one rotated nearest-neighbour gather at the size the
agent sees, e.g. 64x64), so a step costs little more than the Box2D physics.

Observation leaves (report 000's split between what the actor may see and the critic's privileges):

* ``image``: uint8 ``[frame_stack, size, size]``, the last frames in grayscale, newest last. At reset
  the stack holds copies of the first frame (what :class:`softac.buffers.FrameReplayBuffer` rebuilds).
* ``state``: float32 ``[len(STATE_NAMES)]``, privileged car state (see ``STATE_NAMES``).

Reward (report 000 §3.3, as tmrl does in Trackmania): ``tile_reward`` per track tile (checkpoint)
passed since the previous step, minus ``time_penalty`` per step, minus ``offroad_penalty`` per step
with all four wheels off the road. The episode terminates on a completed lap, after
``offroad_limit`` steps off the road in a row, after ``no_progress_limit`` steps without a new tile
(a failure, as tmrl ends it), or on leaving the playfield; it is truncated after ``max_frames``
physics frames (the time limit). Ending a stall as a truncation instead would bootstrap it from the
stalled state's value, which the critic learns from the stationary car at every start, so a stall
would never be learned as a failure.
``info["carracing_score"]`` is CarRacing-v3's own score of the episode so far (1000/N per tile,
-0.1 per frame, -100 for leaving the playfield), so results compare with published ones;
``env.racing.rules: carracing`` makes that score the reward and keeps only CarRacing-v3's endings (lap,
playfield, ``max_frames`` = 1000 frames), which is how a trained policy is scored against them.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.box2d import car_dynamics
from gymnasium.envs.box2d.car_racing import FPS, PLAYFIELD, TRACK_WIDTH, CarRacing
from PIL import Image, ImageDraw

from softac.envs.spec import SUCCESS, EpisodeMetric
from softac.schema import ConfigError, bounded

if TYPE_CHECKING:
    from softac.envs.options import EnvConfig

ENV_ID = "softac/Racing-v0"
# CarRacing-v3's own score of each evaluation episode, under the episode's endings (CarRacing-v3's own ones too
# with env.racing.rules: carracing), so results compare with published CarRacing-v3 scores.
CARRACING_SCORE = EpisodeMetric("carracing_score", "carracing_score", "CarRacing-v3 score (the task's endings)")

STATE_NAMES = ("speed", "lateral_speed", "heading_error", "lateral_offset", "progress", "angular_velocity",
               "steering_angle")
"""The privileged ``state`` leaf: forward and sideways speed (/ 100), heading error against the track
direction (rad), signed offset from the centre line (/ half the road width, + is right), fraction of
the track's tiles visited, yaw rate (rad/s / 5) and front-wheel steering angle (rad)."""

@dataclass(frozen=True)
class RacingConfig:
    """softac/Racing-v0's options (report 000): ``env.racing.*``."""

    size: int = bounded(64, 8)
    """Side of the agent's square view in pixels: the ``image`` leaf is ``[frame_stack, size, size]`` uint8."""
    frame_stack: int = bounded(4, 1)
    """Grayscale frames in the ``image`` leaf, newest last."""
    view: float = bounded(50.0, 0.0, lo_open=True)
    """Side of the square of track the view covers, in CarRacing's world units (the car sits 3/4 down it)."""
    action_repeat: int = bounded(1, 1)
    """Physics frames (of 1/50 s) each action is held for; report 000's presets use 2."""
    tile_reward: float = 1.0
    """Reward per track tile (checkpoint) passed since the previous step."""
    time_penalty: float = bounded(0.05, 0.0)
    """Reward subtracted every step."""
    offroad_penalty: float = bounded(0.5, 0.0)
    """Reward subtracted at every step with all four wheels off the road."""
    offroad_limit: int = bounded(50, 1)
    """The episode ends (a failure) after this many steps off the road in a row."""
    no_progress_limit: int = bounded(100, 1)
    """The episode ends (a failure) after this many steps without a new tile, as tmrl ends a stalled one."""
    max_frames: int = bounded(1000, 1)
    """Time limit in physics frames (a truncation: CarRacing-v3's 1000)."""
    map_resolution: float = bounded(2.0, 0.0, lo_open=True)
    """Pixels per world unit of the track map each view is sampled from."""
    lap_complete_percent: float = bounded(0.95, 0.0, 1.0, lo_open=True)
    """Fraction of the track's tiles to visit for a lap (CarRacing-v3's 0.95)."""
    rules: Literal["softac", "carracing"] = "softac"
    """``softac``: the reward and endings above. ``carracing``: CarRacing-v3's own score as the reward and only its
    endings (lap, leaving the playfield, 1000 frames), to score a policy as published results are."""
    render_size: int = bounded(256, 8)
    """Side in pixels of the frames rendered for videos."""
    features: Optional[Literal["vit"]] = None
    """``vit`` adds the leaf ``features``: each frame's tokens from a frozen ViT (DINO, report 000 §3.5); null: no."""
    vit_path: Optional[str] = None
    """A local Hugging Face model directory (``facebook/dino-vits16`` or ``facebook/dinov2-small``) or weights
    file; null uses a randomly initialised ``vit_arch`` backbone and says so."""
    vit_arch: Literal["dino-vits16", "dinov2-small", "tiny"] = "dino-vits16"
    """The backbone's shape: DINO ViT-S/16, DINOv2 ViT-S/14, or a 2-block ViT for tests."""
    vit_block: int = -1
    """The block whose output tokens are taken (report 000 hooks one; negative counts from the last)."""
    vit_pool: int = bounded(2, 1)
    """The patch tokens are average-pooled to vit_pool x vit_pool, kept with the CLS token (1 + vit_pool^2 tokens)."""
    vit_size: Optional[int] = bounded(None, 1)
    """Frames are resized to this before the ViT (at least its patch size); null keeps the frame's size."""
    vit_dtype: Literal["auto", "bf16", "fp32"] = "auto"
    """The backbone's weights and compute while collecting: ``auto`` is bf16 where the CPU has native bf16 matmuls
    (about half the time per frame), else fp32. Export and inspect run it in fp32."""



# CarRacing-v3's default colours, in grayscale (ITU-R 601 luma): what the frames show.
_LUMA = np.array([0.299, 0.587, 0.114])
ROAD, BACKGROUND, GRASS = (int(round(float(_LUMA @ c))) for c in ([102, 102, 102], [102, 204, 102], [102, 230, 102]))
CURB_WHITE, CURB_RED = 255, int(round(float(_LUMA @ [255, 0, 0])))
CAR, WHEEL = int(round(float(_LUMA @ [204, 0, 0]))), 0


_GRASS_MAPS: dict = {}  # background + grass patches per map geometry


class RacingEnv(CarRacing):
    """CarRacing-v3's physics and track generation with a fast agent's-eye renderer and named leaves."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}
    frame_stacks = ("image",)  # leaves that slide by one frame per step: replayed by FrameReplayBuffer
    episode_metrics = (SUCCESS, CARRACING_SCORE)  # a lap is a success

    def __init__(self, size: int = 64, frame_stack: int = 4, view: float = 50.0, action_repeat: int = 1,
                 tile_reward: float = 1.0, time_penalty: float = 0.05, offroad_penalty: float = 0.5,
                 offroad_limit: int = 50, no_progress_limit: int = 100, max_frames: int = 1000,
                 map_resolution: float = 2.0, lap_complete_percent: float = 0.95, rules: str = "softac",
                 render_mode: str | None = None, render_size: int = 256):
        for name, value, lo in (("size", size, 8), ("frame_stack", frame_stack, 1), ("action_repeat", action_repeat, 1),
                                ("offroad_limit", offroad_limit, 1), ("no_progress_limit", no_progress_limit, 1),
                                ("max_frames", max_frames, 1)):
            if not isinstance(value, int) or value < lo:
                raise ValueError(f"{ENV_ID}: {name} must be an integer >= {lo}, got {value!r}")
        if view <= 0 or map_resolution <= 0:
            raise ValueError(f"{ENV_ID}: view and map_resolution must be > 0, got {view!r}, {map_resolution!r}")
        if rules not in ("softac", "carracing"):
            raise ValueError(f"{ENV_ID}: rules must be 'softac' or 'carracing', got {rules!r}")
        self.rules = rules
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"{ENV_ID}: render_mode must be None or 'rgb_array', got {render_mode!r}")
        super().__init__(render_mode=None, lap_complete_percent=lap_complete_percent, continuous=True)
        self.render_mode, self.render_size = render_mode, render_size
        self.size, self.frame_stack, self.view, self.action_repeat = size, frame_stack, float(view), action_repeat
        self.tile_reward, self.time_penalty, self.offroad_penalty = tile_reward, time_penalty, offroad_penalty
        self.offroad_limit, self.no_progress_limit, self.max_frames = offroad_limit, no_progress_limit, max_frames
        self.map_resolution = float(map_resolution)
        self.observation_space = spaces.Dict({
            "image": spaces.Box(0, 255, (frame_stack, size, size), np.uint8),
            "state": spaces.Box(-np.inf, np.inf, (len(STATE_NAMES),), np.float32),
        })
        # The map covers the playfield plus a view's reach, so every lookup inside the playfield is on it.
        self._margin = PLAYFIELD + view
        self._map_px = int(math.ceil(2 * self._margin * self.map_resolution))
        self._grid = {s: self._view_grid(s) for s in {size, render_size}}
        self._grid_px = {s: (r * self.map_resolution, f * self.map_resolution) for s, (r, f) in self._grid.items()}
        self._car_px = {s: self._car_pixels(s) for s in {size, render_size}}
        self._stack = np.zeros((frame_stack, size, size), np.uint8)
        self._map: np.ndarray | None = None

    # ------------------------------------------------------------------ rendering
    def _view_grid(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Car-frame coordinates (right, forward) of each output pixel's centre; the car sits 3/4 down."""
        s = self.view / n
        c = (np.arange(n) + 0.5) * s
        right = np.broadcast_to(c - self.view / 2, (n, n)).ravel()
        forward = np.broadcast_to((0.75 * self.view - c)[:, None], (n, n)).ravel()
        return right.astype(np.float32), forward.astype(np.float32)

    def _car_pixels(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Flat indices and gray values of the car's pixels: fixed, because the camera follows the car."""
        img = Image.new("L", (n, n), 1)  # 1 marks "not car" (CAR and WHEEL are other values)
        draw = ImageDraw.Draw(img)
        px = n / self.view

        def to_px(points):
            return [((x * car_dynamics.SIZE + self.view / 2) * px, (0.75 * self.view - y * car_dynamics.SIZE) * px)
                    for x, y in points]

        for poly in (car_dynamics.HULL_POLY1, car_dynamics.HULL_POLY2, car_dynamics.HULL_POLY3, car_dynamics.HULL_POLY4):
            draw.polygon(to_px(poly), fill=CAR)
        r, w = car_dynamics.WHEEL_R, car_dynamics.WHEEL_W
        for wx, wy in car_dynamics.WHEELPOS:
            draw.polygon(to_px([(wx - w, wy + r), (wx + w, wy + r), (wx + w, wy - r), (wx - w, wy - r)]), fill=WHEEL)
        a = np.asarray(img).ravel()
        idx = np.flatnonzero(a != 1)
        return idx, a[idx].astype(np.uint8)

    def _world_px(self, x, y):
        return (x + self._margin) * self.map_resolution, (y + self._margin) * self.map_resolution

    def _draw_map(self) -> np.ndarray:
        """The episode's track, once: background, grass patches, road tiles and curbs, as a gray map."""
        key = (self._map_px, self.map_resolution, self._margin)
        if key not in _GRASS_MAPS:  # the same for every track: drawn once per process
            img = Image.new("L", (self._map_px, self._map_px), BACKGROUND)
            draw = ImageDraw.Draw(img)
            g = PLAYFIELD / 20.0  # CarRacing's GRASS_DIM
            for i in range(-20, 20, 2):
                for j in range(-20, 20, 2):
                    draw.rectangle([*self._world_px(g * i, g * j), *self._world_px(g * (i + 1), g * (j + 1))], fill=GRASS)
            _GRASS_MAPS[key] = img
        img = _GRASS_MAPS[key].copy()
        draw = ImageDraw.Draw(img)
        for poly, color in self.road_poly:
            # Road tiles carry numpy colours (CarRacing's road colour); curbs are red/white tuples.
            gray = ROAD if isinstance(color, np.ndarray) else int(round(float(_LUMA @ np.asarray(color))))
            draw.polygon([self._world_px(x, y) for x, y in poly], fill=gray)
        return np.asarray(img).copy()

    def _frame(self, n: int) -> np.ndarray:
        """The agent's view, ``[n, n]`` uint8: one gather from the map along the car's rotated grid."""
        right, forward = self._grid_px[n]
        x, y = self.car.hull.position
        a = self.car.hull.angle
        ca, sa = math.cos(a), math.sin(a)
        # Car frame -> world -> map pixels: forward is the hull's +y axis (-sin a, cos a), right is (cos a, sin a).
        cols = (right * ca - forward * sa + (x + self._margin) * self.map_resolution).astype(np.intp)
        rows = (right * sa + forward * ca + (y + self._margin) * self.map_resolution).astype(np.intp)
        rows *= self._map_px
        rows += cols
        # In the playfield every lookup is on the map (its margin is a view wide); "clip" only guards
        # the last frame of a car that has just left the playfield.
        frame = np.take(self._map_flat, rows, mode="clip")
        idx, val = self._car_px[n]
        frame[idx] = val
        return frame.reshape(n, n)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return np.repeat(self._frame(self.render_size)[:, :, None], 3, axis=2)

    # ------------------------------------------------------------------ state
    def _nearest_tile(self, x: float, y: float) -> int:
        """Index of the nearest centre-line point, searched next to the last one (the car moves < 1 tile a frame)."""
        n, centre, i = len(self._centre_list), self._centre_list, self._tile
        best, best_d = i, math.inf
        for j in range(i - 2, i + 4):
            cx, cy = centre[j % n]
            d = (cx - x) ** 2 + (cy - y) ** 2
            if d < best_d:
                best, best_d = j % n, d
        if best_d > (2 * TRACK_WIDTH) ** 2:  # off the road or skipped ahead: search the whole track
            best = int(np.argmin(np.square(self._centre - (x, y)).sum(1)))
        self._tile = best
        return best

    def _state(self) -> np.ndarray:
        hull = self.car.hull
        x, y = hull.position
        a = hull.angle
        i = self._nearest_tile(x, y)
        beta = self._beta_list[i]
        heading_error = (a - beta + math.pi) % (2 * math.pi) - math.pi
        cx, cy = self._centre_list[i]
        cb, sb = math.cos(beta), math.sin(beta)
        lateral = ((x - cx) * cb + (y - cy) * sb) / TRACK_WIDTH
        vx, vy = hull.linearVelocity
        ca, sa = math.cos(a), math.sin(a)
        forward_speed = -vx * sa + vy * ca
        side_speed = vx * ca + vy * sa
        return np.array([forward_speed / 100.0, side_speed / 100.0, heading_error, lateral,
                         self.tile_visited_count / len(self.track), hull.angularVelocity / 5.0,
                         self.car.wheels[0].joint.angle], np.float32)

    def _on_road(self) -> bool:
        return any(w.tiles for w in self.car.wheels)

    def _obs(self) -> dict:
        return {"image": self._stack.copy(), "state": self._state()}

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)  # track, car, contact listener; its step(None) is ours
        self._map = self._draw_map()
        self._map_flat = self._map.ravel()
        track = np.asarray(self.track, dtype=np.float64)
        self._beta, self._centre, self._tile = track[:, 1], track[:, 2:4].copy(), 0
        self._beta_list, self._centre_list = self._beta.tolist(), self._centre.tolist()
        self._frames = 0
        self._offroad = self._no_progress = 0
        self._score = 0.0
        self._stack[:] = self._frame(self.size)
        return self._obs(), {}

    def step(self, action):
        if action is None:  # CarRacing.reset's own first step: one physics frame (as v3 does), nothing drawn
            self.car.step(1.0 / FPS)
            self.world.Step(1.0 / FPS, 6 * 30, 2 * 30)
            self.t += 1.0 / FPS
            return None, 0.0, False, False, {}
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (3,) or not np.all(np.isfinite(action)):
            raise ValueError(f"{ENV_ID}: action must be 3 finite numbers (steer, gas, brake), got {action!r}")
        action = np.clip(action, self.action_space.low, self.action_space.high)
        tiles_before = self.tile_visited_count
        score, terminated, truncated, left_playfield = 0.0, False, False, False
        offroad_frames = 0
        for _ in range(self.action_repeat):
            self.car.steer(-action[0])
            self.car.gas(action[1])
            self.car.brake(action[2])
            self.car.step(1.0 / FPS)
            self.world.Step(1.0 / FPS, 6 * 30, 2 * 30)
            self.t += 1.0 / FPS
            self._frames += 1
            self.reward -= 0.1  # CarRacing-v3's score: 1000/N per new tile (added by its contact listener), -0.1/frame
            self.car.fuel_spent = 0.0
            offroad_frames += not self._on_road()
            x, y = self.car.hull.position
            if abs(x) > PLAYFIELD or abs(y) > PLAYFIELD:
                left_playfield = True
                break
            if self.tile_visited_count == len(self.track) or self.new_lap:
                break
        score = self.reward - self.prev_reward
        self.prev_reward = self.reward
        if left_playfield:
            score = -100.0
        self._score += score
        tiles = self.tile_visited_count - tiles_before
        offroad = offroad_frames > 0 and not self._on_road()
        self._offroad = self._offroad + 1 if offroad else 0
        self._no_progress = 0 if tiles else self._no_progress + 1
        reward = self.tile_reward * tiles - self.time_penalty - (self.offroad_penalty if offroad else 0.0)
        lap = self.tile_visited_count == len(self.track) or self.new_lap
        terminated = lap or left_playfield
        truncated = self._frames >= self.max_frames
        if self.rules == "carracing":
            reward = score  # CarRacing-v3's reward and endings, to score a policy as published results are
        else:
            terminated = terminated or self._offroad >= self.offroad_limit
            terminated = terminated or self._no_progress >= self.no_progress_limit
        truncated = truncated and not terminated
        self._stack[:-1] = self._stack[1:]
        self._stack[-1] = self._frame(self.size)
        info = {"carracing_score": self._score, "tiles": self.tile_visited_count, "lap_finished": lap,
                "offroad": offroad}
        if terminated or truncated:
            info["is_success"] = lap
        return self._obs(), float(reward), terminated, truncated, info

    def close(self):
        self._destroy()


def make_racing(features: str | None = None, vit_path: str | None = None, vit_arch: str = "dino-vits16",
                vit_block: int = -1, vit_pool: int = 2, vit_size: int | None = None, vit_dtype: str = "auto",
                **kwargs) -> gym.Env:
    """The racing env; with ``features="vit"`` also a ``features`` leaf of frozen ViT (DINO) embeddings.

    ``vit_path``: a local Hugging Face model directory (``facebook/dino-vits16`` or
    ``facebook/dinov2-small``); null uses a randomly initialised ``vit_arch`` backbone and says so.
    ``vit_dtype``: the backbone's weights and compute while collecting, ``bf16``, ``fp32``, or ``auto`` (bf16
    where the CPU has native bf16 matmuls: about half the time per frame). Export and inspect run it in fp32.
    """
    env = RacingEnv(**kwargs)
    if features is None:
        return env
    if features != "vit":
        raise ValueError(f"{ENV_ID}: features must be null or 'vit', got {features!r}")
    import torch

    from softac.nets.fused import native_bf16
    from softac.nets.vit import FrozenViT, ViTFeatures

    dtypes = {"bf16": torch.bfloat16, "fp32": torch.float32, "auto": torch.bfloat16 if native_bf16("cpu") else torch.float32}
    if vit_dtype not in dtypes:
        raise ValueError(f"{ENV_ID}: vit_dtype must be one of {', '.join(dtypes)}, got {vit_dtype!r}")
    vit = FrozenViT.build(vit_path, vit_arch, block=vit_block, pool=vit_pool, image_size=vit_size, dtype=dtypes[vit_dtype])
    return ViTFeatures(env, vit, keep_image=True)


def frozen_vit(options):
    """The frozen ViT of ``env.racing.features: vit`` (a :class:`softac.envs.racing.RacingConfig`), in fp32 as export
    and inspect run it; None without features."""
    if options.features != "vit":
        return None
    from softac.nets.vit import frozen_vit as vit

    return vit(options.vit_path, options.vit_arch, options.vit_block, options.vit_pool, options.vit_size)


def make_task(cfg: EnvConfig, render_mode: str | None = None) -> gym.Env:
    """softac/Racing-v0 with the options of ``cfg.racing``, made by ``gymnasium.make`` as its registration says."""
    if cfg.kwargs:
        raise ConfigError(f"env.kwargs: {ENV_ID} takes its options as env.racing.* keys (softac keys lists them), "
                          f"not as env.kwargs ({', '.join(map(str, cfg.kwargs))})")
    kwargs = dataclasses.asdict(cfg.racing)
    if cfg.max_episode_steps is not None:
        kwargs["max_episode_steps"] = cfg.max_episode_steps
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    return gym.make(ENV_ID, **kwargs)


def register() -> None:
    """softac/Racing-v0, and softac/Trackmania-v0 (the same leaves and actions on the game, through tmrl)."""
    from softac.envs import trackmania

    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point=make_racing, disable_env_checker=True, order_enforce=False)
    trackmania.register()
