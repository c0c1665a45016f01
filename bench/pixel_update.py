"""CPU time of one SAC update from pixels (docs/notes/benchmarks-log-2026-12.md, racing: "The pixel update").

    .venv/bin/python bench/pixel_update.py                       # racing-asymmetric, fp32 and bf16, 1 thread
    .venv/bin/python bench/pixel_update.py --preset racing-symmetric --precision fp32 --rounds 3
    .venv/bin/python bench/pixel_update.py --preset racing-dino-asymmetric     # stored ViT tokens, no CNN
    .venv/bin/python bench/pixel_update.py --precision bf16 --reuse on off --rounds 3   # one encoder pass fewer
    .venv/bin/python bench/pixel_update.py --precision bf16 --image-shift 0 4 --rounds 3  # DrQ's shift's cost
    .venv/bin/python bench/pixel_update.py --precision bf16 --threads 1 2 --rounds 3       # wall ms of a 2nd thread
    .venv/bin/python bench/pixel_update.py --preset racing-dino-asymmetric --precision fp32 --vit-pool 2 4 --rounds 3

Builds the preset's SAC on the racing observation space (4 gray frames and the car state), feeds it random
batches of the preset's size and reports CPU ms per update (the process's CPU clock: far steadier than the wall
clock on a shared machine), the variants alternating in rounds, and the wall-clock ms beside it (what
``--threads 1 2`` shows a second thread buys a run alone on the machine; its CPU time counts both threads).
Batches carry the leaves the learner reads, as the Trainer's replay builds them (the DINO agent's: its stored
ViT tokens, float16, and the car state).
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


def batch(cfg, space, keys, action_dim: int) -> Batch:
    b = cfg.algo.batch_size
    # Image stacks channels_last, as the frame replay gathers them (a contiguous stack costs a transpose more).
    leaf = {"image": lambda: torch.randint(0, 256, (b, *space["image"].shape), dtype=torch.uint8)
            .contiguous(memory_format=torch.channels_last),
            "state": lambda: torch.randn(b, *space["state"].shape),
            "features": lambda: torch.randn(b, *space["features"].shape).half()}
    obs = lambda: {k: leaf[k]() for k in keys}
    return Batch(obs(), torch.rand(b, action_dim) * 2 - 1, torch.randn(b), obs(), torch.full((b,), 0.99))


def update_ms(preset: str, precision: str, n: int, reuse: bool = True,
              image_shift: int | None = None, vit_pool: int | None = None) -> tuple[float, float]:
    """``reuse=False``: the actor step encodes s twice, for pi(.|s) and for Q(s, a~), as before the shared
    encoder's features of s were passed to both; ``image_shift``: ``algo.image_shift`` instead of the preset's;
    ``vit_pool``: ``env.racing.vit_pool`` (the DINO agent's patch grid: 2 gives 4 tokens a frame, 4 gives 16)."""
    from softac.train.loop import read_keys

    cfg = load_config(preset, [f"algo.precision={precision}"]
                      + ([] if image_shift is None else [f"algo.image_shift={image_shift}"])
                      + ([] if vit_pool is None else [f"env.racing.vit_pool={vit_pool}"]))
    racing = cfg.env.racing
    size, stack = racing.size, racing.frame_stack
    leaves = {"image": gym.spaces.Box(0, 255, (stack, size, size), np.uint8),
              "state": gym.spaces.Box(-np.inf, np.inf, (8,), np.float32)}
    if racing.features == "vit":  # ViT-S/16 tokens: CLS + pool^2 patches of 384 per frame
        leaves["features"] = gym.spaces.Box(-np.inf, np.inf, (stack, 1 + racing.vit_pool ** 2, 384), np.float16)
    space = gym.spaces.Dict(leaves)
    algo = make_algo(cfg.algo, space, 3)
    if not reuse:
        algo._reused_leaves = ()
    b = batch(cfg, space, read_keys(algo), 3)
    for _ in range(3):
        algo.update(b)
    t, w = time.process_time(), time.perf_counter()
    for _ in range(n):
        algo.update(b)
    return (time.process_time() - t) / n * 1e3, (time.perf_counter() - w) / n * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="racing-asymmetric")
    p.add_argument("--precision", nargs="+", default=["fp32", "bf16"])
    p.add_argument("--updates", type=int, default=10)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--threads", type=int, nargs="+", default=[1],
                   help="torch threads to time, alternating (the wall ms shows what a second thread buys)")
    p.add_argument("--reuse", nargs="+", choices=["on", "off"], default=["on"],
                   help="the actor step's encoder features of s computed once (on, the default) or twice (off)")
    p.add_argument("--image-shift", type=int, nargs="+", default=[None],
                   help="algo.image_shift values to time (default: the preset's)")
    p.add_argument("--vit-pool", type=int, nargs="+", default=[None],
                   help="env.racing.vit_pool values to time, for a DINO preset (default: the preset's)")
    args = p.parse_args()
    variants = [(pr, r, s, t, vp) for pr in args.precision for r in args.reuse for s in args.image_shift
                for t in args.threads for vp in args.vit_pool]
    name = lambda pr, r, s, t, vp: (f"precision={pr}" + (f" reuse={r}" if len(args.reuse) > 1 else "")
                                    + (f" image_shift={s}" if s is not None else "")
                                    + (f" threads={t}" if len(args.threads) > 1 else "")
                                    + (f" vit_pool={vp}" if vp is not None else ""))
    res: dict[tuple, list[tuple[float, float]]] = {v: [] for v in variants}
    for k in range(args.rounds):
        for v in variants:
            pr, r, s, t, vp = v
            torch.set_num_threads(t)
            res[v].append(update_ms(args.preset, pr, args.updates, r == "on", s, vp))
            print(f"round {k + 1}: {args.preset} {name(*v)}: {res[v][-1][0]:.1f} CPU ms per update "
                  f"({res[v][-1][1]:.1f} ms wall)", flush=True)
    for v, ms in res.items():
        cpu, wall = statistics.median(m[0] for m in ms), statistics.median(m[1] for m in ms)
        print(f"{name(*v)}: median {cpu:.1f} CPU ms per update ({wall:.1f} ms wall) over {len(ms)} rounds")


if __name__ == "__main__":
    main()
