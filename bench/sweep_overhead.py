"""Sweep overhead: a `softac sweep` trial's steps/s against a plain `softac train` of the same config (goal >= 0.95).

    .venv/bin/pip install -e '.[ray]'                              # Optuna and Ray Tune
    .venv/bin/python bench/sweep_overhead.py                       # pendulum, 6000 steps, 2 rounds, here and on Ray
    .venv/bin/python bench/sweep_overhead.py --preset bipedal-walker --steps 4000 --no-ray

Each run is a fresh process: `softac train PRESET`, and `softac sweep` of a one-trial sweep whose space holds one
choice, the config's own actor learning rate, so that the trial trains the very same config (same seed, same
transitions and updates) through everything a sweep adds: Optuna's SQLite storage and sampler, the pruner fed at
every evaluation, and with Ray a Ray Tune trial (OptunaSearch, ASHA, a checkpoint before each report) on a local
Ray. Every run has one torch thread (a Ray trial's thread count is its CPU allocation, 1). The rate is the training
loop's, env steps over the run's elapsed time, as `softac train` prints it: process, Optuna and Ray start-up are not
in it. The runs alternate order round by round, so machine noise hits each alike; the ratio is of the medians. The
load average is printed with every run: on a shared machine identical runs differ a lot, so read the ratio.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

from softac.config import load_config
from softac.log import read_csv


def loop_rate(run_dir: Path) -> float:
    last = read_csv(run_dir / "train.csv")[-1]
    return last["step"] / last["time"]


def run(kind: str, args, root: Path, k: int, sweep_file: Path, overrides: list[str]) -> float:
    softac = [sys.executable, "-m", "softac.cli"]
    if kind == "train":
        run_dir = root / f"train{k}"
        cmd = [*softac, "train", args.preset, *overrides, "--run-dir", str(run_dir)]
    else:
        out = root / f"{kind}{k}"
        cmd = [*softac, "sweep", str(sweep_file), "--out-dir", str(out)] + (["--ray"] if kind == "ray" else [])
        run_dir = out / "trials" / "000" / f"seed{args.seed}"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    rate = loop_rate(run_dir)
    print(f"  {kind:<6} {rate:8.1f} steps/s   (load {os.getloadavg()[0]:.1f})", flush=True)
    return rate


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="pendulum")
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-ray", action="store_true", help="leave out the Ray Tune trial")
    args = p.parse_args()
    n = args.steps
    overrides = [f"run.total_steps={n}", f"run.eval_every={n // 4}", f"run.checkpoint_every={n // 4}",
                 f"run.log_every={max(1, n // 20)}", "run.eval_episodes=2", "run.threads=1", "run.progress=false",
                 f"run.seed={args.seed}", f"algo.learning_starts={min(1000, n // 4)}"]
    cfg = load_config(args.preset, overrides)
    kinds = ["train", "sweep"] + ([] if args.no_ray else ["ray"])
    rates: dict[str, list[float]] = {k: [] for k in kinds}
    with tempfile.TemporaryDirectory(prefix="sweep-overhead-") as tmp:
        root = Path(tmp)
        sweep_file = root / "one-trial.yaml"
        raw = {"extends": args.preset, "sweep": {
            "space": {"algo.lr_actor": {"choice": [cfg.algo.lr_actor]}}, "seeds": [args.seed], "n_trials": 1,
            "sampler": "tpe", "pruner": "median"}}
        for o in overrides:  # the same overrides as the plain run, as the sweep file's config
            key, value = o.split("=", 1)
            node = raw
            *path, last = key.split(".")
            for part in path:
                node = node.setdefault(part, {})
            node[last] = yaml.safe_load(value)
        sweep_file.write_text(yaml.safe_dump(raw, sort_keys=False))
        print(f"{args.preset} ({cfg.env.id}, {cfg.algo.name}), {n} env steps per run, 1 torch thread; "
              f"{args.rounds} rounds of {', '.join(kinds)}")
        for k in range(args.rounds):
            order = kinds if k % 2 == 0 else kinds[::-1]
            print(f"round {k + 1}: {' -> '.join(order)}")
            for kind in order:
                rates[kind].append(run(kind, args, root, k, sweep_file, overrides))
    base = statistics.median(rates["train"])
    print(f"\nmedian steps/s: " + ", ".join(f"{k} {statistics.median(v):.1f}" for k, v in rates.items()))
    for kind in kinds[1:]:
        ratio = statistics.median(rates[kind]) / base
        print(f"{kind} trial / plain softac train: {ratio:.3f}  (goal >= 0.95: {'met' if ratio >= 0.95 else 'NOT met'})")


if __name__ == "__main__":
    main()
