"""Env speed: softac/Racing-v0 (rendering the agent's 64x64 view) against CarRacing-v3, in the same run.

Both envs step single-process with the same random actions (steer, gas, brake), resetting at
episode ends; the figure is env steps per second including resets and rendering. Optionally the
cost of encoders per frame: the CNN and a frozen ViT-S/16 (random init: the speed does not depend
on the weights).

    .venv/bin/python bench/racing_speed.py --steps 3000 --encoders --memory
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

import softac  # noqa: F401  (registers softac/Racing-v0)


def steps_per_second(env: gym.Env, steps: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    actions = np.stack([rng.uniform(-1, 1, steps), rng.uniform(0, 1, steps), rng.uniform(0, 0.2, steps)], 1)
    actions = actions.astype(np.float32)
    env.reset(seed=seed)
    t = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - t)


def encoder_ms(size: int, repeats: int = 20) -> dict:
    from softac.nets.cnn import NatureCNN
    from softac.fast import native_bf16
    from softac.nets.vit import FrozenViT

    out = {}
    cnn = NatureCNN(4, size, 256).eval()
    x = torch.randint(0, 255, (1, 4, size, size), dtype=torch.uint8)
    with torch.inference_mode():
        cnn(x)
        t = time.perf_counter()
        for _ in range(repeats):
            cnn(x)
    out["cnn (4-frame stack)"] = 1000 * (time.perf_counter() - t) / repeats
    # fp32, and bf16 weights (env.racing.vit_dtype: auto picks bf16 where the CPU has native bf16 matmuls)
    dtypes = {"fp32": torch.float32, **({"bf16": torch.bfloat16} if native_bf16("cpu") else {})}
    for vit_size in (size, 96, 224):
        for name, dtype in dtypes.items():
            vit = FrozenViT.build(None, "dino-vits16", image_size=vit_size, quiet=True, dtype=dtype)
            frame = torch.randint(0, 255, (1, size, size), dtype=torch.uint8)
            with torch.inference_mode():
                vit(frame)
                t = time.perf_counter()
                for _ in range(max(3, repeats // 4)):
                    vit(frame)
            out[f"vit-s/16 {name} at {vit_size}x{vit_size} (1 frame)"] = \
                1000 * (time.perf_counter() - t) / max(3, repeats // 4)
    return out


def replay_memory(size: int, capacity: int = 1_000_000) -> dict:
    """Bytes per transition of the frame replay at ``capacity`` (allocated, never touched) vs naive stacks."""
    from softac.buffers.frames import FrameReplayBuffer

    env = gym.make("softac/Racing-v0", size=size)
    space = env.observation_space
    buf = FrameReplayBuffer(capacity, space, 3, 0.99, 1, frame_keys=("image",))
    naive = 2 * (int(np.prod(space["image"].shape)) + 4 * space["state"].shape[0]) + 4 * 3 + 4 + 4
    out = {"frames_per_transition": buf.frames_per_transition, "bytes_per_transition": buf.bytes_per_transition(),
           "naive_bytes_per_transition": naive}
    del buf
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=3000, help="env steps per env (CarRacing-v3 gets a tenth)")
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--encoders", action="store_true", help="also time the CNN and ViT-S/16 per frame")
    p.add_argument("--memory", action="store_true", help="also the replay's bytes per transition at 1e6")
    args = p.parse_args()
    torch.set_num_threads(args.threads)

    ours = gym.make("softac/Racing-v0", size=args.size)
    peer = gym.make("CarRacing-v3")
    # CarRacing-v3 is ~10x slower: a tenth of the steps measures it just as well.
    peer_sps = steps_per_second(peer, max(300, args.steps // 10))
    ours_sps = steps_per_second(ours, args.steps)
    print(f"CarRacing-v3 (96x96 RGB, pygame):         {peer_sps:8.0f} steps/s")
    print(f"softac/Racing-v0 ({args.size}x{args.size} gray, 4 frames): {ours_sps:8.0f} steps/s"
          f"  ({ours_sps / peer_sps:.1f}x CarRacing-v3; goal >= 1330 steps/s: {'met' if ours_sps >= 1330 else 'NOT met'})")
    if args.memory:
        m = replay_memory(args.size)
        print(f"frame replay, 1e6 transitions: {m['frames_per_transition']:.4f} frames and "
              f"{m['bytes_per_transition']:.0f} bytes per transition (obs + next_obs stacks stored naively: "
              f"{m['naive_bytes_per_transition']} bytes, 8 frames)")
    if args.encoders:
        for name, ms in encoder_ms(args.size).items():
            print(f"  encoder {name:<34} {ms:7.2f} ms/frame  (env + encoder: {1000 / (1000 / ours_sps + ms):6.0f} steps/s)")


if __name__ == "__main__":
    main()
