"""The SAC update against this CPU's roofline: its FLOPs, the GEMM rate of this CPU at the update's own matmul
shapes, and the fraction of that rate the update reaches; then what the whole loop spends beyond the update.

    .venv/bin/python bench/roofline.py                        # BipedalWalker's SAC (24 obs, 4 actions, 256x256, batch 256)
    .venv/bin/python bench/roofline.py --critic quantile      # TQC (bipedal-walker's critic)
    .venv/bin/python bench/roofline.py --threads 2 --loop 0   # 2 threads, without the whole-loop run

1. The update's matmuls: one update of the learner as a run builds it (``algo.precision: auto``, its default
   path), run eagerly under a dispatch mode that records every matmul the update calls (aten mm, addmm, bmm,
   baddbmm and oneDNN's fused linear), with its shape and dtype. Its FLOPs are 2 M N K summed over them.
2. The GEMM floor: each recorded matmul timed alone, on tensors of its shape and dtype, many times in a row; the
   floor is the sum of their times, what the update's matmuls cost at this CPU's own rate at these shapes (small
   and skinny GEMMs run well below a CPU's peak; this rate, not the peak, is the roofline an update can reach).
   The rate is FLOPs / floor.
3. The update: the same learner's update compiled as a run compiles it (``algo.compile: on``), ms per update over
   ``--updates`` calls after a warm-up; its fraction of the roofline is floor / update time.
4. The whole loop (``--loop N``): ``softac train bipedal-walker-sac`` (or ``--preset``) for N env steps with updates,
   its ms per env step from train.csv, less the update's ms: what the loop spends beyond the update (env step,
   replay add and sample, acting, logging).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import torch
from torch.utils._python_dispatch import TorchDispatchMode

MATMULS = {"mm", "addmm", "bmm", "baddbmm", "_linear_pointwise", "linear"}


class RecordMatmuls(TorchDispatchMode):
    """Records (op, shapes, dtype) of every matmul dispatched while active."""

    def __init__(self):
        super().__init__()
        self.calls: list[tuple[str, tuple, torch.dtype, int]] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.__name__.split(".")[0]
        if name in MATMULS:
            shapes = tuple(tuple(a.shape) for a in args if isinstance(a, torch.Tensor))
            dtype = next(a.dtype for a in args if isinstance(a, torch.Tensor))
            self.calls.append((name, shapes, dtype, flops(name, shapes)))
        return func(*args, **(kwargs or {}))


def flops(name: str, shapes: tuple) -> int:
    """2 M N K of one matmul call (times the batch for bmm), from its input shapes."""
    if name in ("addmm",):
        (m, k), (_, n) = shapes[1], shapes[2]
        return 2 * m * n * k
    if name == "mm":
        (m, k), (_, n) = shapes[0], shapes[1]
        return 2 * m * n * k
    if name in ("bmm", "baddbmm"):
        a, b = (shapes[0], shapes[1]) if name == "bmm" else (shapes[1], shapes[2])
        return 2 * a[0] * a[1] * a[2] * b[2]
    # linear / oneDNN's linear + bias + activation: input [..., in], weight [out, in]
    x, w = shapes[0], shapes[1]
    return 2 * int(np.prod(x[:-1])) * w[0] * w[1]


def bipedal_learner(critic: str, compile_mode: str, precision: str = "auto"):
    from softac.algos.sac import SACLearner
    from softac.config import SACConfig

    space = gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (24,), np.float32)})
    extra = {"critic": "quantile"} if critic == "quantile" else {}
    cfg = SACConfig(hidden_sizes=(256, 256), batch_size=256, compile=compile_mode, precision=precision,
                    **extra)
    return SACLearner(cfg, space, 4)


def random_batch(b: int = 256):
    return SimpleNamespace(obs={"state": torch.randn(b, 24)}, next_obs={"state": torch.randn(b, 24)},
                           action=torch.rand(b, 4) * 2 - 1, reward=torch.randn(b), discount=torch.full((b,), .99))


def record(learner, batch) -> list:
    for _ in range(3):  # past the first calls' one-off work (weight copies, lazy state)
        learner.update(batch)
    with RecordMatmuls() as rec:
        learner.update(batch)
    return rec.calls


def time_gemm(name: str, shapes: tuple, dtype: torch.dtype, reps: int) -> float:
    """Seconds per call of one matmul of these shapes, alone, ``reps`` calls in a row (median of 5 bursts)."""
    args = [torch.randn(s).to(dtype) for s in shapes]
    if name == "mm":
        f = lambda: torch.mm(args[0], args[1])
    elif name == "addmm":
        f = lambda: torch.addmm(args[0], args[1], args[2])
    elif name == "bmm":
        f = lambda: torch.bmm(args[0], args[1])
    elif name == "baddbmm":
        f = lambda: torch.baddbmm(args[0], args[1], args[2])
    else:
        f = lambda: torch.nn.functional.linear(args[0], args[1], args[2] if len(args) > 2 else None)
    for _ in range(max(reps // 5, 3)):
        f()
    bursts = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(reps):
            f()
        bursts.append((time.perf_counter() - t) / reps)
    return statistics.median(bursts)


def update_ms(learner, batch, n: int) -> float:
    learner.compile_update(total_updates=10**9)
    for _ in range(max(n // 5, 20)):  # the compile happens at the first call
        learner.update(batch)
    bursts = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(n // 5):
            learner.update(batch)
        bursts.append((time.perf_counter() - t) / (n // 5) * 1e3)
    return statistics.median(bursts)


def loop_ms(preset: str, steps: int, threads: int, critic: str, precision: str) -> float:
    """ms per env step of a short ``softac train`` (after 1000 random steps and 300 settling updates)."""
    from softac.log import read_csv

    warm, settle = 1000, 300
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "softac.cli", "train", preset, "--run-dir", f"{tmp}/run",
               f"algo.learning_starts={warm}", f"run.total_steps={warm + settle + steps}", f"run.threads={threads}",
               "algo.compile=on", "run.eval_every=1000000000", "run.eval_episodes=1",
               "run.checkpoint_every=1000000000", f"run.log_every={settle}", "run.progress=false"]
        if critic == "quantile":
            cmd.append("algo.critic=quantile")
        cmd.append(f"algo.precision={precision}")
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode:
            raise SystemExit(f"the loop run failed:\n{out.stderr[-2000:]}")
        at = {int(r["step"]): r["time"] for r in read_csv(Path(tmp) / "run" / "train.csv")}
    start = max(s for s in at if s <= warm + settle)
    end = max(at)
    return (at[end] - at[start]) / (end - start) * 1e3


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--critic", choices=["ensemble", "quantile"], default="ensemble")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--updates", type=int, default=1000, help="timed compiled updates")
    p.add_argument("--reps", type=int, default=200, help="timed calls of each matmul shape")
    p.add_argument("--loop", type=int, default=3000, help="env steps of the whole-loop run (0: none)")
    p.add_argument("--preset", default="bipedal-walker-sac")
    p.add_argument("--precision", default="auto", help="algo.precision: auto, bf16, fp32-fused or fp32 (as the "
                   "AVX2-only CPUs' auto resolves, fp32-fused)")
    args = p.parse_args(argv)
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)  # as a run does (run.flush_denormal): denormal Adam moments slow every op
    from softac.fast import resolve_precision

    batch = random_batch()
    calls = record(bipedal_learner(args.critic, "off", args.precision), batch)
    if not calls:
        raise SystemExit("no matmul was recorded in the update")
    total = sum(c[3] for c in calls)
    cache: dict = {}
    floor = 0.0
    for name, shapes, dtype, _ in calls:
        key = (name, shapes, dtype)
        if key not in cache:
            cache[key] = time_gemm(name, shapes, dtype, args.reps)
        floor += cache[key]
    learner = bipedal_learner(args.critic, "on", args.precision)
    ms = update_ms(learner, batch, args.updates)
    dtypes = sorted({str(c[2]).replace("torch.", "") for c in calls})
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
               "?")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    print(f"{cpu}, {args.threads} thread(s), commit {commit}, SAC ({args.critic} critic) on BipedalWalker's sizes, "
          f"precision {args.precision} = {resolve_precision('sac', args.precision, 'cpu')}, matmuls in {', '.join(dtypes)}")
    print(f"| update FLOPs | matmul calls (shapes) | GEMM floor at its shapes | GEMM rate there | compiled update "
          f"| fraction of the roofline |\n|---|---|---|---|---|---|\n"
          f"| {total / 1e9:.3f} GFLOP | {len(calls)} ({len(cache)}) | {floor * 1e3:.2f} ms | "
          f"{total / floor / 1e9:.1f} GFLOP/s | {ms:.2f} ms | {floor * 1e3 / ms:.0%} |")
    if args.loop:
        step = loop_ms(args.preset, args.loop, args.threads, args.critic, args.precision)
        print(f"\nwhole loop ({args.preset}, compiled, {args.loop} env steps with updates): {step:.2f} ms per env "
              f"step = the update {ms:.2f} ms + {step - ms:.2f} ms beyond it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
