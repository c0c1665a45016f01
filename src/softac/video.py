"""Videos of a policy: mp4 (ffmpeg from imageio-ffmpeg) or gif, chosen by the file suffix."""

from __future__ import annotations

import os
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import torch

from softac.algos.common import obs_to_tensor
from softac.config import EnvConfig
from softac.envs import make_env
from softac.envs.tasks import scored_env

# Frames are rendered off-screen (rgb_array): no window, so SDL needs no display.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

MUJOCO_GL_NOTE = ("no display: MuJoCo renders off-screen with MUJOCO_GL=egl (set MUJOCO_GL=osmesa or glfw to choose "
                  "another OpenGL platform)")


def offscreen_gl() -> bool:
    """Where there is no display and MUJOCO_GL is unset, choose EGL, which renders without one (MuJoCo's default,
    GLFW, needs a window); returns whether it did. Read by Gymnasium when a MuJoCo env first renders."""
    if os.environ.get("MUJOCO_GL") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return False
    os.environ["MUJOCO_GL"] = "egl"
    return True


def is_mujoco(env) -> bool:
    return hasattr(env.unwrapped, "mujoco_renderer")


def record(actor, env_cfg: EnvConfig, path: Path, episodes: int = 1, seed: int = 0, fps: int = 50,
           max_frames: int = 3000, device="cpu", factory=None) -> dict:
    """Render ``episodes`` deterministic episodes into ``path``; returns frames and returns written, and ``note``:
    a line to show where softac chose the OpenGL platform (MUJOCO_GL=egl without a display), else None.
    ``factory``: the user's env (``train(env=...)``) instead of ``env.id``."""
    path = Path(path)
    if path.suffix not in (".mp4", ".gif"):
        raise ValueError(f"video file must end in .mp4 or .gif, got {path.name}")
    chose_gl = offscreen_gl()
    # The task's own score, as evaluations give it.
    env = make_env(scored_env(env_cfg), render_mode="rgb_array", factory=factory)
    frames, returns = [], []
    try:
        for ep in range(episodes):
            total = episode_frames(actor, env, seed + ep, frames, max_frames, device)
            returns.append(total)
    finally:
        env.close()
    write(path, frames, fps)
    note = MUJOCO_GL_NOTE if chose_gl and is_mujoco(env) else None
    return {"frames": len(frames), "returns": returns, "path": str(path), "note": note}


def render(env):
    """``env.render()``; a MuJoCo env that finds no OpenGL platform is a one-line error naming MUJOCO_GL."""
    try:
        return env.render()
    except Exception as e:  # noqa: BLE001 - mujoco.FatalError, or an AttributeError of a half-made renderer
        if not is_mujoco(env):
            raise
        from softac.config import ConfigError

        gl = os.environ.get("MUJOCO_GL", "glfw (unset)")
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:120]
        raise ConfigError(f"video: MuJoCo found no OpenGL platform with MUJOCO_GL={gl} ({first}); without a display "
                          f"set MUJOCO_GL=egl (libEGL, apt-get install libegl1) or MUJOCO_GL=osmesa (apt-get install "
                          f"libosmesa6)") from None


def episode_frames(actor, env, seed: int, frames: list, max_frames: int, device="cpu") -> float:
    """Play one deterministic episode on a render env, appending its frames; returns the episode's return."""
    obs, _ = env.reset(seed=seed)
    recurrent = getattr(actor, "recurrent", False)  # a recurrent actor's memory starts afresh with each episode
    if recurrent:
        actor.reset_memory()
    frames.append(render(env))
    done, total = False, 0.0
    while not done and len(frames) < max_frames:
        with torch.inference_mode():
            a = actor.act(obs_to_tensor({k: np.asarray(v)[None] for k, v in obs.items()}, device), True)
        if not torch.isfinite(a).all():
            from softac.nonfinite import nonfinite_action

            raise nonfinite_action(actor, f"video episode (seed {seed}), step {len(frames) - 1}")
        obs, r, term, trunc, _ = env.step(a[0].cpu().numpy())
        if recurrent:
            actor.observe_reward([float(r)])
        total += float(r)
        done = term or trunc
        frames.append(env.render())
    return total


def write(path: Path, frames: list, fps: int) -> None:
    if path.suffix == ".gif":
        # Every other frame, each shown for two frame times. imageio's `duration` is in milliseconds (since 2.28);
        # a GIF keeps delays in hundredths of a second. Pillow merges a frame equal to the one before into it,
        # adding up their delays, so the playing time stays the episode's.
        imageio.mimsave(path, frames[::2], duration=1000 * 2 / fps, loop=0)
    else:
        imageio.mimsave(path, frames, fps=fps, macro_block_size=1)


def label(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` with ``text`` written in its top-left corner (white on a dark box, readable on any scene)."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(np.ascontiguousarray(frame))
    draw = ImageDraw.Draw(img)
    box = draw.textbbox((4, 4), text)
    draw.rectangle((box[0] - 3, box[1] - 3, box[2] + 3, box[3] + 3), fill=(0, 0, 0))
    draw.text((4, 4), text, fill=(255, 255, 255))
    return np.asarray(img)


class TrainingVideos:
    """Report 002 VII: a clip of the current policy every ``every`` training episodes, then one compilation.

    Clips are ``videos/episode_<N>.mp4`` (N = training episodes finished when it was recorded); ``finish``
    writes ``videos/training.mp4``: all clips in order, each frame labelled ``episode N``. Clips use their
    own render env and seeds, so recording never changes the training episodes.
    """

    CLIP_SEED = 2_000_000  # clip episodes never share seeds with training or evaluation episodes

    def __init__(self, env_cfg: EnvConfig, every: int, run_dir: Path, fps: int = 15, max_frames: int = 1000,
                 factory=None):
        self.factory = factory  # the user's env (train(env=...)), else env_cfg.id
        self.env_cfg, self.every, self.fps, self.max_frames = env_cfg, every, fps, max_frames
        self.dir = Path(run_dir) / "videos"
        self.episodes = 0  # training episodes finished so far

    def clips(self) -> list[tuple[int, Path]]:
        found = [(int(p.stem.split("_")[1]), p) for p in self.dir.glob("episode_*.mp4")]
        return sorted(found)

    def episode_done(self, actor) -> None:
        """A training episode finished: every ``every``-th one, record a clip of the current policy."""
        self.episodes += 1
        if self.episodes % self.every == 0:
            self.record_clip(actor, self.episodes)

    def record_clip(self, actor, episode: int) -> Path:
        self.dir.mkdir(parents=True, exist_ok=True)
        env = make_env(self.env_cfg, render_mode="rgb_array", factory=self.factory)
        frames: list = []
        try:
            episode_frames(actor, env, self.CLIP_SEED + episode, frames, self.max_frames)
        finally:
            env.close()
        path = self.dir / f"episode_{episode:07d}.mp4"
        write(path, frames, self.fps)
        return path

    def finish(self) -> Path | None:
        """Write the labelled compilation of every clip so far; None when there is none."""
        clips = self.clips()
        if not clips:
            return None
        frames = []
        for episode, path in clips:
            frames += [label(f, f"episode {episode}") for f in imageio.mimread(path, memtest=False)]
        out = self.dir / "training.mp4"
        write(out, frames, self.fps)
        return out

    def state_dict(self) -> dict:
        return {"episodes": self.episodes}

    def load_state_dict(self, state: dict) -> None:
        self.episodes = state["episodes"]
