"""Training speed of SAC+HER on parking-v0: softac (1..N async envs) against Stable-Baselines3, in one run.

Both sides use the same settings (parking-sac-her: no walls, 100-step episodes, HER future k=4,
batch 256, two 256-unit layers, gamma 0.95, tau 0.05, lr 1e-3, one gradient step per env step) and
one torch thread (``--threads`` sets another count for both sides). Steps/s are measured once learning has started (random warm-up steps excluded)
and exclude evaluation; softac's one-off compile of the update (``algo.compile``, on here as in any long run) falls
in the 100 steps between the warm-up and the timed window.

    .venv/bin/python bench/parking_speed.py --steps 1500 --envs 1 --precision auto --beside --repeats 3

Each side runs in its own process; besides wall-clock steps/s over the timed window the table gives the
CPU time per env step of that process and its env workers over the same window: on a machine whose cores
are shared, wall time depends on the neighbours, CPU time much less.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

WARMUP = 500  # random-action steps before learning starts, on both sides
START = WARMUP + 100  # the timed window opens here, once updates are running


def cpu_seconds() -> float:
    """CPU time (user + system) of this process and its direct children (async env workers), from /proc."""
    me = os.getpid()
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the process ended while we looked
        pid, ppid = int(stat.parent.name), int(fields[1])
        if pid == me or ppid == me:
            total += (int(fields[11]) + int(fields[12])) / tick
    return total


def softac_window(steps: int, n_envs: int, seed: int, precision: str = "fp32", threads: int = 1,
                  beside: bool = False, compile: str = "on") -> tuple[float, float]:
    """(steps/s, CPU ms per step) of softac over the timed window, read at the loop's train-log rows."""
    from softac.config import load_config
    from softac.log import RunLogger
    from softac.train.loop import train

    marks: list[tuple[int, float, float]] = []
    log = RunLogger.log

    def timed_log(self, kind, step, row):  # the bench's clock: the loop logs every run.log_every steps
        if kind == "train":
            marks.append((step, time.perf_counter(), cpu_seconds()))
        return log(self, kind, step, row)

    RunLogger.log = timed_log
    cfg = load_config("parking-sac-her", [f"env.n_envs={n_envs}", f"algo.learning_starts={WARMUP}",
                                          f"run.total_steps={WARMUP + steps}", "run.eval_every=100000000",
                                          "run.eval_episodes=1", "run.checkpoint_every=100000000",
                                          "run.log_every=100", "run.progress=false", f"run.threads={threads}",
                                          f"run.seed={seed}", f"algo.precision={precision}",
                                          f"env.step_beside_update={str(beside).lower()}", f"algo.compile={compile}"])
    with tempfile.TemporaryDirectory() as d:
        train(cfg, run_dir=Path(d) / "run")
    start = next(m for m in marks if m[0] >= START)
    end = marks[-1]
    n = end[0] - start[0]
    return n / (end[1] - start[1]), 1e3 * (end[2] - start[2]) / n


def sb3_window(steps: int, seed: int) -> tuple[float, float]:
    """(steps/s, CPU ms per step) of Stable-Baselines3's SAC + HerReplayBuffer over the same window."""
    import gymnasium as gym
    import highway_env  # noqa: F401
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == START:
                self.t0, self.c0 = time.perf_counter(), cpu_seconds()
            return True

    env = gym.wrappers.TimeLimit(gym.make("parking-v0", config={"add_walls": False, "duration": 1e9}), 100)
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
                learning_starts=WARMUP, batch_size=256, gamma=0.95, tau=0.05, learning_rate=1e-3,
                buffer_size=1_000_000, policy_kwargs=dict(net_arch=[256, 256]), seed=seed, device="cpu", verbose=0)
    clock = Clock()
    model.learn(WARMUP + steps, callback=clock)
    n = WARMUP + steps - START
    return n / (time.perf_counter() - clock.t0), 1e3 * (cpu_seconds() - clock.c0) / n


def _child(side: str, steps: int, n_envs: int, seed: int, precision: str = "fp32",
           threads: int = 1, beside: bool = False, compile: str = "on") -> tuple[float, float]:
    """Time one side in a fresh process (no state shared between the two sides)."""
    out = subprocess.run([sys.executable, __file__, "--one", side, "--steps", str(steps), "--envs", str(n_envs),
                          "--seed", str(seed), "--precision", precision, "--threads", str(threads), "--compile", compile,
                          *(["--beside"] if beside else [])],
                         capture_output=True, text=True,
                         check=True).stdout
    rate, cpu = out.strip().splitlines()[-1].split()
    return float(rate), float(cpu)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1500, help="env steps timed after the warm-up")
    p.add_argument("--envs", type=int, nargs="+", default=[1, 4], help="softac env counts to time")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-sb3", action="store_true", help="time softac only")
    p.add_argument("--precision", nargs="+", default=["fp32"], help="softac algo.precision values to time")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads for both sides")
    p.add_argument("--beside", action="store_true",
                   help="also time softac with env.step_beside_update (the env steps in its own process during the update)")
    p.add_argument("--compile", default="on", choices=["auto", "on", "off"],
                   help="softac's algo.compile (on: what a long run gets; the compile falls before the timed window)")
    p.add_argument("--repeats", type=int, default=1, help="rounds, each timing every row once (medians reported)")
    p.add_argument("--one", choices=["softac", "sb3"], help=argparse.SUPPRESS)  # internal: time one side here
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if args.one:
        rate, cpu = sb3_window(args.steps, args.seed) if args.one == "sb3" else softac_window(
            args.steps, args.envs[0], args.seed, args.precision[0], args.threads, args.beside, args.compile)
        print(rate, cpu)
        return
    rows: list[tuple[str, tuple]] = [] if args.no_sb3 else [("sb3 SAC+HER (1 env)", ("sb3", 1, "fp32", False))]
    for n, precision in [(n, pr) for n in args.envs for pr in args.precision]:
        rows.append((f"softac SAC+HER ({n} env{'s' if n > 1 else ''}, {precision})", ("softac", n, precision, False)))
        if args.beside:
            rows.append((f"softac SAC+HER ({n} env{'s' if n > 1 else ''} stepped beside the update, {precision})",
                         ("softac", n, precision, True)))
    results: dict[str, list[tuple[float, float]]] = {key: [] for key, _ in rows}
    for r in range(args.repeats):  # every row once per round, so slow phases of the machine hit all rows
        for key, (side, n, precision, beside) in rows:
            results[key].append(_child(side, args.steps, n, args.seed, precision, args.threads, beside, args.compile))
            print(f"round {r + 1}: {key}: %.1f steps/s, %.1f CPU ms/step" % results[key][-1], flush=True)
    med = {key: (float(np.median([x[0] for x in v])), float(np.median([x[1] for x in v]))) for key, v in results.items()}
    base = med.get("sb3 SAC+HER (1 env)")
    print(f"\n| run | steps/s after warm-up (median of {args.repeats}) | vs SB3 | CPU ms per env step "
          "(process + env workers) | vs SB3 |\n|---|---|---|---|---|")
    for key, (rate, cpu) in med.items():
        runs = ", ".join(f"{x[0]:.1f}" for x in results[key])
        ratio = f"{rate / base[0]:.2f}x | {cpu:.1f} | {base[1] / cpu:.2f}x" if base else f"- | {cpu:.1f} | -"
        print(f"| {key} | {rate:.1f} ({runs}) | {ratio} |")


if __name__ == "__main__":
    main()
