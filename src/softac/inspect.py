"""Pictures of what the agent sees (report 000's future work): CNN feature maps and ViT attention maps.

``softac inspect RUN --frames N`` drives the run's deterministic policy for N steps and, for each
step, writes one PNG: the frame stack the actor saw, then for a CNN actor the strongest channels of
each convolution, and for an actor on frozen ViT features the CLS-to-patch attention of the
backbone's last block over the newest frame (DINO's attention maps).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from softac.algos.common import obs_to_tensor
from softac.config import ConfigError
from softac.envs import make_env
from softac.envs.tasks import frozen_features
from softac.policy import actor_encoder

CHANNELS = 6  # channels shown per convolution: the most active ones on that frame


def _leaf_cnns(actor) -> dict:
    from softac.nets.cnn import NatureCNN

    out = {}
    for key, m in getattr(actor_encoder(actor), "leaf", {}).items():
        m = getattr(m, "module", m)  # a shared encoder read through Detached
        if isinstance(m, NatureCNN):
            out[key] = m
    return out


def _picture(path: Path, stack: np.ndarray, cnn_maps: list[np.ndarray], attention: np.ndarray | None, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = 1 + len(cnn_maps) + (attention is not None)
    cols = max(stack.shape[0], CHANNELS, 2)
    fig, axes = plt.subplots(rows, cols, figsize=(1.6 * cols, 1.7 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for i, frame in enumerate(stack):
        axes[0, i].imshow(frame, cmap="gray", vmin=0, vmax=255)
        axes[0, i].set_title(f"frame t-{len(stack) - 1 - i}" if i < len(stack) - 1 else "frame t", fontsize=7)
    for r, maps in enumerate(cnn_maps, start=1):
        strongest = np.argsort(maps.reshape(len(maps), -1).mean(1))[::-1][:CHANNELS]
        for c, ch in enumerate(strongest):
            axes[r, c].imshow(maps[ch], cmap="viridis")
            axes[r, c].set_title(f"conv{r} ch{ch}", fontsize=7)
    if attention is not None:
        newest = stack[-1]
        axes[-1, 0].imshow(newest, cmap="gray", vmin=0, vmax=255)
        axes[-1, 0].set_title("frame t", fontsize=7)
        axes[-1, 1].imshow(newest, cmap="gray", vmin=0, vmax=255)
        h, w = newest.shape
        axes[-1, 1].imshow(attention, cmap="inferno", alpha=0.6, extent=(0, w, h, 0), interpolation="nearest")
        axes[-1, 1].set_title("ViT CLS attention", fontsize=7)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def inspect_run(run: str | Path, frames: int = 8, out: str | Path | None = None, seed: int = 0,
                image_key: str = "image") -> list[Path]:
    """Write one PNG per step for ``frames`` steps of the deterministic policy; returns the paths."""
    from softac.policy import load_learner

    if frames < 1:
        raise ConfigError(f"--frames must be >= 1, got {frames}")
    cfg, algo, state = load_learner(run)
    cnns, vit = _leaf_cnns(algo.actor), frozen_features(cfg.env)
    if not cnns and vit is None:
        raise ConfigError(f"{run}: the actor reads no image through a CNN or a ViT (its leaves: "
                          f"{', '.join(getattr(actor_encoder(algo.actor), 'keys', ()))}); nothing to picture")
    run = Path(run)
    out = Path(out) if out else (run if run.is_dir() else run.parent) / "inspect"
    env = make_env(cfg.env)
    paths = []
    try:
        obs, _ = env.reset(seed=seed)
        if image_key not in obs:
            raise ConfigError(f"{run}: the env has no {image_key!r} leaf to picture; leaves: {', '.join(obs)}")
        out.mkdir(parents=True, exist_ok=True)
        for t in range(frames):
            stack = np.asarray(obs[image_key])
            batch = obs_to_tensor({k: np.asarray(v)[None] for k, v in obs.items()}, torch.device("cpu"))
            maps = []
            for key, cnn in cnns.items():
                maps += [m[0].numpy() for m in cnn.feature_maps(batch[key])]
            attention = vit.attention(torch.as_tensor(stack[-1])[None])[0].numpy() if vit is not None else None
            path = out / f"step{t:04d}.png"
            _picture(path, stack, maps, attention, f"{cfg.env.id} at {state['step']} training steps: step {t}")
            paths.append(path)
            with torch.inference_mode():
                action = algo.actor.act(batch, True)[0].numpy()
            if not np.isfinite(action).all():
                from softac.policy import nonfinite_action

                raise nonfinite_action(algo.actor, f"inspect step {t}")
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                obs, _ = env.reset()
    finally:
        env.close()
    return paths


def _heads_picture(path: Path, frame: np.ndarray, heads: np.ndarray, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 2 + len(heads)
    fig, axes = plt.subplots(1, cols, figsize=(1.7 * cols, 2.0), squeeze=False)
    h, w = frame.shape
    maps = [("frame", None), ("mean of heads", heads.mean(0))] + [(f"head {i}", m) for i, m in enumerate(heads)]
    for ax, (name, att) in zip(axes[0], maps):
        ax.axis("off")
        ax.imshow(frame, cmap="gray", vmin=0, vmax=255)
        if att is not None:
            ax.imshow(att, cmap="inferno", alpha=0.6, extent=(0, w, h, 0), interpolation="nearest")
        ax.set_title(name, fontsize=7)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def inspect_vit(vit_path: str | None, out: str | Path, frames: int = 8, data: str | Path | None = None,
                arch: str = "dino-vits16", image_size: int | None = None, seed: int = 0) -> list[Path]:
    """One PNG per frame: the last block's CLS-to-patch attention of each head of a ViT (e.g. the weights
    ``softac pretrain dino`` wrote, or published DINO ones; None: the random-init backbone), over frames of the
    task (``data``: a frames file; else collected by the scripted driver), as DINO's figures show them."""
    from softac.nets.vit import FrozenViT
    from softac.pretrain.config import DinoConfig
    from softac.pretrain.frames import FrameSet, collect

    if frames < 1:
        raise ConfigError(f"--frames must be >= 1, got {frames}")
    vit = FrozenViT.build(vit_path, arch, image_size=image_size, quiet=True).eval()
    if data is not None:
        fs = FrameSet.load(data)
        pick = np.linspace(0, len(fs) - 1, min(frames, len(fs))).round().astype(int)
        shown = fs.frames[pick]
    else:
        fs = collect(DinoConfig().env, 25 * frames, "scripted", seed, 50)
        shown = fs.frames[24::25][:frames]  # the 25th frame of each short episode: the car on its way
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    heads = vit.attention(torch.as_tensor(shown), heads=True).numpy()  # [n, heads, grid, grid]
    name = vit_path or f"random-init {arch}"
    paths = []
    for i, (frame, att) in enumerate(zip(shown, heads)):
        path = out / f"attention{i:04d}.png"
        _heads_picture(path, frame, att, f"{name}: last block's CLS attention, frame {i}")
        paths.append(path)
    return paths
