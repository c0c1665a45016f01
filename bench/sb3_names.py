"""One Pendulum program written against Stable-Baselines3's names, run on softac and on SB3, both results printed.

The program below is SB3's usual SAC script, unchanged: ``SAC("MlpPolicy", env, learning_rate=..., buffer_size=...,
train_freq=..., ent_coef="auto", policy_kwargs=dict(net_arch=...))``, ``learn(total_timesteps=...)``,
``evaluate_policy(model, model.get_env(), n_eval_episodes=..., deterministic=True)``. On softac those names become
its config keys (``softac.sb3``); the run's config.yaml shows them as softac's. Each library runs the program in a
fresh process on one thread (SB3 first, then softac), in a temporary folder.

    .venv/bin/python bench/sb3_names.py                 # 3,000 steps each (a check that both run it; a minute)
    .venv/bin/python bench/sb3_names.py --steps 20000   # long enough for Pendulum to learn (~-150 to -200)

Needs the bench extra (``pip install 'softac[bench]'``: stable-baselines3==2.9.2).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

PROGRAM = """
model = SAC("MlpPolicy", "Pendulum-v1", learning_rate=1e-3, buffer_size=50_000, learning_starts=1000,
            batch_size=256, tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1, ent_coef="auto",
            target_entropy="auto", policy_kwargs=dict(net_arch=[64, 64]), seed=0, verbose=0, device="cpu")
model.learn(total_timesteps=STEPS, progress_bar=False)
mean, std = evaluate_policy(model, model.get_env(), n_eval_episodes=10, deterministic=True)
"""

IMPORTS = {
    "sb3": "from stable_baselines3 import SAC\nfrom stable_baselines3.common.evaluation import evaluate_policy",
    "softac": "from softac import SAC, evaluate_policy",
}


def run_one(library: str, steps: int) -> dict:
    """Run PROGRAM with ``library``'s names in this process; returns its figures."""
    import torch

    torch.set_num_threads(1)
    namespace = {"STEPS": steps}
    exec(IMPORTS[library], namespace)
    start = time.perf_counter()
    exec(PROGRAM, namespace)
    wall = time.perf_counter() - start
    model = namespace["model"]
    out = {"library": library, "steps": steps, "mean": float(namespace["mean"]), "std": float(namespace["std"]),
           "wall_s": wall}
    if library == "softac":  # what the SB3 names became
        algo, buf = model.config.algo, model.config.buffer
        out["config"] = {"algo.lr_actor": algo.lr_actor, "algo.lr_critic": algo.lr_critic,
                         "algo.lr_alpha": algo.lr_alpha, "buffer.capacity": buf.capacity,
                         "algo.learn_alpha": algo.learn_alpha, "algo.alpha": algo.alpha,
                         "algo.hidden_sizes": list(algo.hidden_sizes), "algo.update_every": algo.update_every,
                         "algo.gradient_steps": algo.gradient_steps, "run_dir": str(model.run_dir)}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--one", choices=sorted(IMPORTS), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one:
        print(json.dumps(run_one(args.one, args.steps)))
        return
    print("the program (the same text for both):" + PROGRAM)
    results = []
    for library in ("sb3", "softac"):
        with tempfile.TemporaryDirectory() as tmp:
            done = subprocess.run([sys.executable, os.path.abspath(__file__), "--one", library, "--steps",
                                   str(args.steps)], cwd=tmp, capture_output=True, text=True)
        if done.returncode:
            raise SystemExit(f"{library}: the program failed:\n{done.stderr[-2000:]}")
        results.append(json.loads(done.stdout.strip().splitlines()[-1]))
    for r in results:
        print(f"{r['library']:>6}: {r['steps']} steps in {r['wall_s']:.1f} s ({r['steps'] / r['wall_s']:.0f} steps/s), "
              f"evaluate_policy over 10 episodes: {r['mean']:.1f} ± {r['std']:.1f}")
    sb3, softac = results
    print(f"softac / SB3: {sb3['wall_s'] / softac['wall_s']:.2f}x the speed; return {softac['mean']:.1f} vs "
          f"{sb3['mean']:.1f}")
    print("softac's config.yaml from SB3's names: " + ", ".join(f"{k}={v}" for k, v in softac["config"].items()
                                                               if k != "run_dir"))


if __name__ == "__main__":
    main()
