"""Videos of a policy: mp4 (ffmpeg from imageio-ffmpeg) or gif, chosen by the file suffix."""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import torch

from softac.algos.common import obs_to_tensor
from softac.config import EnvConfig
from softac.envs import make_env


def record(actor, env_cfg: EnvConfig, path: Path, episodes: int = 1, seed: int = 0, fps: int = 50,
           max_frames: int = 3000) -> dict:
    """Render ``episodes`` deterministic episodes into ``path``; returns frames and returns written."""
    path = Path(path)
    if path.suffix not in (".mp4", ".gif"):
        raise ValueError(f"video file must end in .mp4 or .gif, got {path.name}")
    env = make_env(env_cfg, render_mode="rgb_array")
    frames, returns = [], []
    try:
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            frames.append(env.render())
            done, total = False, 0.0
            while not done and len(frames) < max_frames:
                with torch.inference_mode():
                    a = actor.act(obs_to_tensor({k: np.asarray(v)[None] for k, v in obs.items()}, "cpu"), True)
                obs, r, term, trunc, _ = env.step(a[0].numpy())
                total += float(r)
                done = term or trunc
                frames.append(env.render())
            returns.append(total)
    finally:
        env.close()
    if path.suffix == ".gif":
        imageio.mimsave(path, frames[::2], duration=2 / fps, loop=0)
    else:
        imageio.mimsave(path, frames, fps=fps, macro_block_size=1)
    return {"frames": len(frames), "returns": returns, "path": str(path)}
