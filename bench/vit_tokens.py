"""Do a random-init ViT-S/16's tokens still tell racing frames apart? (docs/notes/benchmarks-log-2026-12.md, "The first DINO-asymmetric run")

    .venv/bin/python bench/vit_tokens.py [--frames 50] [--blocks 0 2 5 8 11]

Drives softac/Racing-v0 (64x64) with a fixed weaving policy, keeps every 6th frame, and for each hooked block
reports how the frames' tokens (CLS + 2x2 pooled patches) spread: their spread relative to their norm, the
effective rank of the centred tokens, and the correlation between token distances and pixel distances over all
frame pairs. Deep random transformers can collapse their tokens to one direction; a correlation near 1 says the
block keeps the frames' geometry.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

import softac.envs  # noqa: F401 (registers softac/Racing-v0)
from softac.nets.vit import FrozenViT


def frames(n: int, seed: int = 3) -> torch.Tensor:
    env = gym.make("softac/Racing-v0", size=64, frame_stack=4, action_repeat=2)
    obs, _ = env.reset(seed=seed)
    rng, out = np.random.default_rng(0), []
    while len(out) < n:
        for _ in range(6):
            obs, _, term, trunc, _ = env.step(np.array([rng.uniform(-0.5, 0.5), 0.6, 0.0], np.float32))
            if term or trunc:
                obs, _ = env.reset()
        out.append(obs["image"][-1].copy())
    env.close()
    return torch.as_tensor(np.stack(out))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=50)
    p.add_argument("--blocks", type=int, nargs="+", default=[0, 2, 5, 8, 11])
    args = p.parse_args()
    torch.set_num_threads(1)
    x = frames(args.frames)
    pix = x.float().flatten(1)
    pix = pix - pix.mean(0)
    for block in args.blocks:
        tokens = FrozenViT.build(None, "dino-vits16", block=block, pool=2, quiet=True)(x).flatten(1)
        c = tokens - tokens.mean(0)
        spread = float(c.norm(dim=1).mean() / tokens.norm(dim=1).mean())
        s = torch.linalg.svdvals(c)
        q = s / s.sum()
        rank = float(torch.exp(-(q * q.clamp_min(1e-12).log()).sum()))
        corr = float(torch.corrcoef(torch.stack([torch.cdist(pix, pix).flatten(), torch.cdist(c, c).flatten()]))[0, 1])
        print(f"block {block:2d}: relative spread {spread:.3f}, effective rank {rank:.1f}, "
              f"distance correlation with pixels {corr:.3f}", flush=True)


if __name__ == "__main__":
    main()
