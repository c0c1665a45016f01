"""Training speed of SAC+HER on parking-v0: softac (1..N async envs) against Stable-Baselines3, in one run.

Both sides use the same settings (parking-sac-her: no walls, 100-step episodes, HER future k=4,
batch 256, two 256-unit layers, gamma 0.95, tau 0.05, lr 1e-3, one gradient step per env step) and
one torch thread. Steps/s are measured once learning has started (random warm-up steps excluded)
and exclude evaluation.

    .venv/bin/python bench/parking_speed.py --steps 1500 --envs 1 4

Each side runs in its own process; besides wall-clock steps/s the table gives the CPU time per env step of
that process and its env workers, which is what a shared machine can compare fairly.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

WARMUP = 500  # random-action steps before learning starts, on both sides


def softac_steps_per_s(steps: int, n_envs: int, seed: int) -> float:
    from softac.config import load_config
    from softac.log import read_csv
    from softac.train.loop import train

    cfg = load_config("parking-sac-her", [f"env.n_envs={n_envs}", f"algo.learning_starts={WARMUP}",
                                          f"run.total_steps={WARMUP + steps}", "run.eval_every=100000000",
                                          "run.eval_episodes=1", "run.checkpoint_every=100000000",
                                          "run.log_every=100", "run.progress=false", "run.threads=1",
                                          f"run.seed={seed}"])
    with tempfile.TemporaryDirectory() as d:
        res = train(cfg, run_dir=Path(d) / "run")
        rows = read_csv(res.run_dir / "train.csv")
    start = next(r for r in rows if r["step"] >= WARMUP + 100)  # the first row with updates in it
    end = rows[-1]
    return (end["step"] - start["step"]) / (end["time"] - start["time"])


def sb3_steps_per_s(steps: int, seed: int) -> float:
    import gymnasium as gym
    import highway_env  # noqa: F401
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == WARMUP + 100:
                self.t0 = time.perf_counter()
            return True

    env = gym.wrappers.TimeLimit(gym.make("parking-v0", config={"add_walls": False, "duration": 1e9}), 100)
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
                learning_starts=WARMUP, batch_size=256, gamma=0.95, tau=0.05, learning_rate=1e-3,
                buffer_size=1_000_000, policy_kwargs=dict(net_arch=[256, 256]), seed=seed, device="cpu", verbose=0)
    clock = Clock()
    model.learn(WARMUP + steps, callback=clock)
    return (steps - 100) / (time.perf_counter() - clock.t0)  # timed from step WARMUP + 100, like softac's side


def _child(side: str, steps: int, n_envs: int, seed: int) -> tuple[float, float]:
    """Time one side in a fresh process: (steps/s after warm-up, CPU ms per env step over the whole run).

    The CPU time is the child's and its env workers' (RUSAGE_CHILDREN), warm-up steps included, so it
    counts what a run costs on a machine whose cores are shared, where wall time depends on the neighbours.
    """
    import resource
    import subprocess
    import sys

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = subprocess.run([sys.executable, __file__, "--one", side, "--steps", str(steps), "--envs", str(n_envs),
                          "--seed", str(seed)], capture_output=True, text=True, check=True).stdout
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return float(out.strip().splitlines()[-1]), 1e3 * cpu / (WARMUP + steps)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1500, help="env steps timed after the warm-up")
    p.add_argument("--envs", type=int, nargs="+", default=[1, 4], help="softac env counts to time")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-sb3", action="store_true", help="time softac only")
    p.add_argument("--one", choices=["softac", "sb3"], help=argparse.SUPPRESS)  # internal: time one side here
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.one:
        rate = sb3_steps_per_s(args.steps, args.seed) if args.one == "sb3" else softac_steps_per_s(
            args.steps, args.envs[0], args.seed)
        print(rate)
        return
    results = {}
    if not args.no_sb3:
        results["sb3 SAC+HER (1 env)"] = _child("sb3", args.steps, 1, args.seed)
        print("sb3 SAC+HER (1 env): %.1f steps/s, %.1f CPU ms/step" % results["sb3 SAC+HER (1 env)"], flush=True)
    for n in args.envs:
        key = f"softac SAC+HER ({n} env{'s' if n > 1 else ''})"
        results[key] = _child("softac", args.steps, n, args.seed)
        print(f"{key}: %.1f steps/s, %.1f CPU ms/step" % results[key], flush=True)
    base = results.get("sb3 SAC+HER (1 env)")
    print("\n| run | steps/s after warm-up | vs SB3 | CPU ms per env step (all processes) | vs SB3 |\n|---|---|---|---|---|")
    for key, (rate, cpu) in results.items():
        ratio = f"{rate / base[0]:.2f}x | {cpu:.1f} | {base[1] / cpu:.2f}x" if base else f"- | {cpu:.1f} | -"
        print(f"| {key} | {rate:.1f} | {ratio} |")


if __name__ == "__main__":
    main()
