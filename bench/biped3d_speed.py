"""Env steps per second of softac/Biped3D-v0 (report 001's 3D biped, MuJoCo), one process, no rendering.

Issue 25's goal: >= 2,000 env steps/s, so the env step does not dominate a SAC update. Measured three ways on
uniform random actions (the robot falls and flails, which costs MuJoCo more contacts than walking does), with
Gymnasium's own MuJoCo walkers stepped in the same run for scale:

* ``env``: the Biped3DEnv alone (physics, observation leaves, the nine reward terms);
* ``make_env``: as a run steps it, with softac's wrappers (time limit, term sums, replayable episodes);
* ``Walker2d-v5`` / ``Humanoid-v5``: Gymnasium's tasks through ``gymnasium.make``, for comparison.

The main figure is steps per second of process CPU time, which a busy shared machine disturbs far less than
wall time; wall-time figures are printed beside it.

    .venv/bin/python bench/biped3d_speed.py --steps 20000
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def steps_per_s(env, steps: int, seed: int) -> tuple[float, float]:
    """(steps/s of process CPU time, steps/s of wall time) over ``steps`` random-action steps, resets included."""
    rng = np.random.default_rng(seed)
    shape = env.action_space.shape
    low, high = env.action_space.low, env.action_space.high
    actions = rng.uniform(low, high, (steps, *shape)).astype(np.float32)
    env.reset(seed=seed)
    cpu, wall = time.process_time(), time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    env.close()
    return steps / cpu, steps / wall


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frame-skip", type=int, default=5, help="physics steps of 4 ms per action (default 50 Hz)")
    args = p.parse_args()

    import gymnasium as gym

    from softac.config import load_config
    from softac.envs import make_env
    from softac.envs.biped3d import Biped3DEnv

    cfg = load_config("biped3d", [f"env.biped3d.frame_skip={args.frame_skip}"])
    cases = [("softac/Biped3D-v0 env", lambda: Biped3DEnv(frame_skip=args.frame_skip)),
             ("softac/Biped3D-v0 make_env", lambda: make_env(cfg.env)),
             ("Walker2d-v5 (Gymnasium)", lambda: gym.make("Walker2d-v5")),
             ("Humanoid-v5 (Gymnasium)", lambda: gym.make("Humanoid-v5"))]
    print(f"{args.steps} random-action steps each, frame_skip {args.frame_skip} "
          f"({4 * args.frame_skip} ms per action), no rendering, one process")
    print(f"{'env':<30} {'steps/s (CPU)':>14} {'steps/s (wall)':>15}")
    for name, make in cases:
        cpu, wall = steps_per_s(make(), args.steps, args.seed)
        print(f"{name:<30} {cpu:>14.0f} {wall:>15.0f}")


if __name__ == "__main__":
    main()
