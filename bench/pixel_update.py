"""CPU time of one SAC update from pixels (BENCHMARKS.md, racing: "The pixel update").

    .venv/bin/python bench/pixel_update.py                       # racing-asymmetric, fp32 and bf16, 1 thread
    .venv/bin/python bench/pixel_update.py --preset racing-symmetric --precision fp32 --rounds 3

Builds the preset's SAC on the racing observation space (4 gray frames and the car state), feeds it random
batches of the preset's size and reports CPU ms per update (the process's CPU clock: far steadier than the wall
clock on a shared machine), the precisions alternating in rounds.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
import torch

from softac.algos import make_algo
from softac.buffers import Batch
from softac.config import load_config


def batch(cfg, space, action_dim: int) -> Batch:
    b = cfg.algo.batch_size
    obs = lambda: {"image": torch.randint(0, 256, (b, *space["image"].shape), dtype=torch.uint8),
                   "state": torch.randn(b, *space["state"].shape)}
    return Batch(obs(), torch.rand(b, action_dim) * 2 - 1, torch.randn(b), obs(), torch.full((b,), 0.99))


def cpu_ms(preset: str, precision: str, n: int) -> float:
    cfg = load_config(preset, [f"algo.precision={precision}"])
    size, stack = cfg.env.kwargs.get("size", 64), cfg.env.kwargs.get("frame_stack", 4)
    space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (stack, size, size), np.uint8),
                             "state": gym.spaces.Box(-np.inf, np.inf, (8,), np.float32)})
    algo, b = make_algo(cfg.algo, space, 3), batch(cfg, space, 3)
    for _ in range(3):
        algo.update(b)
    t = time.process_time()
    for _ in range(n):
        algo.update(b)
    return (time.process_time() - t) / n * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="racing-asymmetric")
    p.add_argument("--precision", nargs="+", default=["fp32", "bf16"])
    p.add_argument("--updates", type=int, default=10)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    res: dict[str, list[float]] = {pr: [] for pr in args.precision}
    for r in range(args.rounds):
        for pr in args.precision:
            res[pr].append(cpu_ms(args.preset, pr, args.updates))
            print(f"round {r + 1}: {args.preset} precision={pr}: {res[pr][-1]:.1f} CPU ms per update", flush=True)
    for pr, v in res.items():
        print(f"{pr}: median {statistics.median(v):.1f} CPU ms per update over {len(v)} rounds")


if __name__ == "__main__":
    main()
