"""Training speed of the algorithm family (TD3, DDPG, PPO, linear SARSA) against Stable-Baselines3, in one run.

Both sides: BipedalWalker-v3, one torch thread, the same settings per learner, one env.
* TD3 / DDPG: SB3's TD3 defaults ([400, 300] actor and critics, batch 256, lr 1e-3, one gradient step
  per env step, Gaussian noise 0.1); DDPG is the same with one critic, no smoothing, no delay (SB3's DDPG).
  Steps/s are measured once learning has started (the random warm-up is excluded on both sides).
* PPO: SB3's defaults (n_steps 2048, batch 64, 10 epochs, [64, 64] tanh, GAE 0.95); ours adds obs and
  reward normalisation (SB3 without VecNormalize does neither, which only makes ours slower).
  Steps/s over whole rollouts + updates, after the first rollout and update.
* SARSA has no SB3 counterpart; its figure stands alone (discretising BipedalWalker would not fit in
  memory, so it runs on MountainCarContinuous-v0, the task of its test).
Evaluation is excluded everywhere. The main figure is steps per second of process CPU time (this
process, one thread, one env in-process), which a busy shared machine disturbs far less than wall
time; wall-time figures are printed beside it.

    .venv/bin/python bench/family_speed.py --steps 2000 --ppo-steps 10240
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

WARMUP = 1000  # random-action steps before off-policy learning starts, on both sides
ENV = "BipedalWalker-v3"


def softac_steps_per_s(preset: str, overrides: list[str], total: int, start_step: int, seed: int) -> tuple[float, float]:
    """(steps/s of process CPU time, steps/s of wall time) between ``start_step`` and ``total``."""
    from softac.config import load_config
    from softac.log import RunLogger
    from softac.train.loop import Trainer, prepare_run_dir

    class ClockLog(RunLogger):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            self.marks: list = []

        def log(self, kind, step, values):
            super().log(kind, step, values)
            if kind == "train":
                self.marks.append((step, time.process_time(), time.perf_counter()))

    cfg = load_config(preset, [*overrides, f"run.total_steps={total}", "run.eval_every=100000000",
                               "run.eval_episodes=1", "run.checkpoint_every=100000000", "run.log_every=100",
                               "run.progress=false", "run.threads=1", f"run.seed={seed}"])
    with tempfile.TemporaryDirectory() as d:
        run_dir = Path(d) / "run"
        prepare_run_dir(run_dir, False, False)
        trainer, log = Trainer(cfg, run_dir), ClockLog(run_dir, tensorboard=False)
        try:
            trainer.run(log)
        finally:
            trainer.close()
            log.close()
    start = next(m for m in log.marks if m[0] >= start_step)
    end = log.marks[-1]
    return (end[0] - start[0]) / (end[1] - start[1]), (end[0] - start[0]) / (end[2] - start[2])


TD3_OURS = ["algo=td3", f"env.id={ENV}", "algo.hidden_sizes=[400,300]", "algo.batch_size=256", "algo.lr_actor=1e-3",
            "algo.lr_critic=1e-3", "algo.exploration_sigma=0.1", f"algo.learning_starts={WARMUP}"]
DDPG_OURS = [*TD3_OURS, "algo.n_critics=1", "algo.policy_delay=1", "algo.target_noise=0.0"]
PPO_OURS = ["algo=ppo", f"env.id={ENV}", "algo.hidden_sizes=[64,64]", "algo.n_steps=2048", "algo.batch_size=64",
            "algo.n_epochs=10", "algo.lr=3e-4"]


PPO_START = 2048 + 100  # PPO's clock starts after its first rollout and update (which holds softac's compile)


def sb3_steps_per_s(name: str, steps: int, seed: int) -> float:
    import gymnasium as gym
    import numpy as np
    from stable_baselines3 import DDPG, PPO, TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    class Clock(BaseCallback):
        def __init__(self, start: int):
            super().__init__()
            self.start, self.t0 = start, None

        def _on_step(self) -> bool:
            if self.t0 is None and self.num_timesteps >= self.start:
                self.t0 = (self.num_timesteps, time.process_time(), time.perf_counter())
            return True

    env = gym.make(ENV)
    if name == "ppo":
        model, start = PPO("MlpPolicy", env, seed=seed, device="cpu"), PPO_START
    else:
        noise = NormalActionNoise(np.zeros(4), 0.1 * np.ones(4))
        cls = TD3 if name == "td3" else DDPG
        model = cls("MlpPolicy", env, learning_starts=WARMUP, action_noise=noise, seed=seed, device="cpu",
                    policy_kwargs={"net_arch": [400, 300]})
        start = WARMUP + 100
    clock = Clock(start)
    model.learn(steps, callback=clock)
    n, cpu, wall = clock.t0
    return (steps - n) / (time.process_time() - cpu), (steps - n) / (time.perf_counter() - wall)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2000, help="off-policy env steps measured after the warm-up")
    p.add_argument("--ppo-steps", type=int, default=10240, help="PPO env steps (whole rollouts of 2048; the first "
                   "is not timed)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-sb3", action="store_true", help="softac only")
    p.add_argument("--compile", choices=["on", "off", "auto"], default="on",
                   help="softac's algo.compile for TD3 / DDPG / PPO (default on: a long run's auto compiles, this "
                        "short one would not; the compile falls in the untimed warm-up)")
    p.add_argument("--learners", nargs="+", default=["td3", "ddpg", "ppo", "sarsa"],
                   choices=["td3", "ddpg", "ppo", "sarsa"])
    args = p.parse_args()
    torch.set_num_threads(1)
    total = WARMUP + 100 + args.steps
    rows = []
    compiled = [f"algo.compile={args.compile}"]
    for name, preset, over, n, start in (("td3", "pendulum", TD3_OURS + compiled, total, WARMUP + 100),
                                         ("ddpg", "pendulum", DDPG_OURS + compiled, total, WARMUP + 100),
                                         ("ppo", "pendulum", PPO_OURS + compiled, args.ppo_steps, PPO_START)):
        if name not in args.learners:
            continue
        (ours, ours_wall) = softac_steps_per_s(preset, over, n, start, args.seed)
        line = f"{name:5s} softac {ours:6.0f} steps/s CPU ({ours_wall:4.0f} wall)"
        if not args.no_sb3:
            theirs, theirs_wall = sb3_steps_per_s(name, n, args.seed)
            line += f"   SB3 {theirs:6.0f} steps/s CPU ({theirs_wall:4.0f} wall)   ratio {ours / theirs:.2f}x"
        print(line, flush=True)
    if "sarsa" not in args.learners:
        return
    sarsa, sarsa_wall = softac_steps_per_s("mountaincar-sarsa", [], 20000, 100, args.seed)
    print(f"sarsa softac {sarsa:6.0f} steps/s CPU ({sarsa_wall:4.0f} wall)   MountainCarContinuous-v0, "
          f"no SB3 counterpart", flush=True)


if __name__ == "__main__":
    main()
