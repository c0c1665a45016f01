"""DINO pretraining throughput: frames per second of ``softac pretrain dino``'s step, per backbone, on this CPU.

    .venv/bin/python bench/dino_pretrain.py                                  # tiny and ViT-S/16 at 64x64, 1 thread
    .venv/bin/python bench/dino_pretrain.py --arch dino-vits16 --threads 1 2 --steps 5
    .venv/bin/python bench/dino_pretrain.py --local-crops 0 2 6 10          # what each local crop costs
    .venv/bin/python bench/dino_pretrain.py --arch tiny --patch 16 8        # the tiny ViT with 8-pixel patches

One step is the whole of a pretraining step: the multi-crop augmentation of a batch, the teacher's forward on the
2 global crops, the student's forward and backward on all crops, AdamW, the teacher's EMA and the centre. The
figure is frames (not crops) per second, by the process's CPU clock (steadier than the wall clock on a shared
machine; with 2 threads it counts both) and by the wall clock, after one step of warm-up. The settings are the
defaults of ``softac pretrain dino`` (batch 64, 2 local crops, head 512-256-256 with batch norm) unless changed
here; the frames are the racing task's (collected once, 512 of them). From the figure, a pretraining of E epochs
over N frames takes about E x N / (frames per second) seconds.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time

import torch

from softac.pretrain.config import load
from softac.pretrain.frames import collect
from softac.pretrain.run import DinoPretraining


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        return "unknown CPU"


def measure(arch: str, threads: int, local_crops: int, steps: int, batch: int, precision: str, frames,
            patch: int = 0) -> tuple:
    torch.set_num_threads(threads)
    cfg = load(None, [f"arch={arch}", f"local_crops_number={local_crops}", f"batch_size={batch}",
                      f"precision={precision}", "freeze_last_layer=0"] + ([f"patch_size={patch}"] if patch else []))
    run = DinoPretraining(cfg, None, frames)
    run.train_step()  # warm-up: first-call allocations
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for _ in range(steps):
        run.train_step()
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return steps * batch / cpu, steps * batch / wall, run.bf16


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arch", nargs="+", default=["tiny", "dino-vits16"])
    p.add_argument("--threads", type=int, nargs="+", default=[1])
    p.add_argument("--local-crops", type=int, nargs="+", default=[2])
    p.add_argument("--patch", type=int, nargs="+", default=[0], help="patch sides (0: the arch's own)")
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--precision", default="auto", choices=["auto", "bf16", "fp32"])
    args = p.parse_args()
    frames = collect(load(None).env, 512, "scripted", seed=0, episode_steps=128)
    print(f"{cpu_name()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; torch {torch.__version__}")
    print("| arch | patch | threads | local crops | bf16 | frames/s (CPU clock) | frames/s (wall) |")
    print("|---|---|---|---|---|---|---|")
    for arch in args.arch:
        for patch in args.patch:
            for threads in args.threads:
                for n in args.local_crops:
                    cpu_rate, wall_rate, bf16 = measure(arch, threads, n, args.steps, args.batch, args.precision,
                                                        frames, patch)
                    print(f"| {arch} | {patch or 'own'} | {threads} | {n} | {'yes' if bf16 else 'no'} | "
                          f"{cpu_rate:.1f} | {wall_rate:.1f} |", flush=True)


if __name__ == "__main__":
    main()
