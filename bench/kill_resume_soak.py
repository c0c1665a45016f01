"""Kill-and-resume soak: runs killed at random moments (SIGKILL, SIGTERM, SIGINT) and resumed with the same command
until done must end bit for bit where the uninterrupted run ends.

A small Pendulum SAC with ``buffer.save_with_checkpoint=true`` runs once uninterrupted (the reference), then
``--runs`` times under fire: each attempt is ``softac train pendulum ... --run-dir D`` plus ``--resume`` where
``D/checkpoint.pt`` exists, else ``--force`` (the rule ``softac compare`` follows), and is sent a random signal after
a random time, up to ``--kills`` times per run; then it runs to the end. After every kill the directory must hold a
checkpoint that loads (the one before the kill, or a newer one), and a SIGTERM / SIGINT that reached the training
loop must have checkpointed the step it names. A finished run is exact when its checkpoint (weights, optimiser
state, replay, step and update counts) equals the reference's and its logs do, but for the clock columns.

    .venv/bin/python bench/kill_resume_soak.py --runs 3 --steps 3000
"""

from __future__ import annotations

import argparse
import csv
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

CLOCK = {"time", "steps_per_s"}  # log columns that measure the machine, not the run
SIGNALS = (signal.SIGKILL, signal.SIGTERM, signal.SIGINT)


def command(run_dir: Path, steps: int) -> list[str]:
    base = [sys.executable, "-m", "softac.cli", "train", "pendulum", "algo.hidden_sizes=[32,32]",
            "algo.batch_size=32", "algo.learning_starts=500", f"run.total_steps={steps}", "run.checkpoint_every=250",
            "run.log_every=250", "run.eval_every=1000", "run.eval_episodes=1", "run.progress=false",
            "run.threads=1", "algo.compile=off", "buffer.capacity=20000", "buffer.save_with_checkpoint=true",
            "--run-dir", str(run_dir)]
    return base + (["--resume"] if (run_dir / "checkpoint.pt").exists() else ["--force"])


ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}


def attempt(run_dir: Path, steps: int, delay: float | None, sig, log: Path) -> tuple[int, bool]:
    """One start of the command; ``sig`` sent after ``delay`` seconds if it still runs. (exit code, signalled)."""
    with open(log, "w") as err:
        proc = subprocess.Popen(command(run_dir, steps), stdout=subprocess.DEVNULL, stderr=err, env=ENV)
        try:
            return proc.wait(timeout=delay), False
        except subprocess.TimeoutExpired:
            proc.send_signal(sig)
            return proc.wait(), True


def same(a, b) -> bool:
    """Nested state dicts equal, tensors bit for bit."""
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b


def logs(run_dir: Path) -> dict:
    out = {}
    for name in ("train.csv", "eval.csv", "episodes.csv"):
        with open(run_dir / name, newline="") as f:
            out[name] = [{k: v for k, v in r.items() if k not in CLOCK} for r in csv.DictReader(f)]
    out["final_eval.txt"] = (run_dir / "final_eval.txt").read_text()
    return out


def exact(run_dir: Path, reference: Path) -> tuple[bool, str]:
    from softac.train.checkpoint import load_checkpoint

    a, b = load_checkpoint(reference), load_checkpoint(run_dir)
    for key in ("step", "updates", "algo", "buffer", "collector", "rng"):
        if not same(a[key], b[key]):
            return False, f"checkpoint {key} differs"
    la, lb = logs(reference), logs(run_dir)
    for name in la:
        if la[name] != lb[name]:
            return False, f"{name} differs"
    return True, "exact"


def check_after_kill(run_dir: Path, had_step: int | None, stderr: str) -> str | None:
    """What is wrong with the directory after a kill (None: nothing)."""
    from softac.train.checkpoint import CheckpointError, load_checkpoint

    if not (run_dir / "checkpoint.pt").exists():
        return None if had_step is None else "the checkpoint is gone"
    try:
        step = load_checkpoint(run_dir)["step"]
    except CheckpointError as e:
        return f"the checkpoint does not load: {e}"
    if had_step is not None and step < had_step:
        return f"the checkpoint went back from step {had_step} to {step}"
    said = re.search(r"interrupted by SIG\w+ at step (\d+)", stderr)
    if said and int(said.group(1)) != step:
        return f"the run said it checkpointed step {said.group(1)}, the checkpoint holds {step}"
    return None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--kills", type=int, default=5, help="signals per run at most, then it runs to the end")
    p.add_argument("--seed", type=int, default=0, help="seeds the signal times and kinds")
    p.add_argument("--keep", help="folder for the runs (default: a temporary one)")
    args = p.parse_args()
    rnd = random.Random(args.seed)
    from softac.train.checkpoint import load_checkpoint

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.keep or tmp)
        root.mkdir(parents=True, exist_ok=True)
        reference = root / "reference"
        t0 = time.perf_counter()
        code, _ = attempt(reference, args.steps, None, None, root / "reference.log")
        wall = time.perf_counter() - t0
        if code != 0:
            raise SystemExit(f"the reference run failed (exit {code}): {(root / 'reference.log').read_text()}")
        print(f"reference: {args.steps} steps in {wall:.1f}s (process start included)")
        tried = survived = during_write = resumed = exact_runs = 0
        by_signal = {s.name: [0, 0] for s in SIGNALS}
        for i in range(args.runs):
            run_dir = root / f"run{i}"
            kills, notes, broken = 0, [], None
            while True:
                had = load_checkpoint(run_dir)["step"] if (run_dir / "checkpoint.pt").exists() else None
                sig = rnd.choice(SIGNALS) if kills < args.kills else None
                delay = rnd.uniform(0.2, 0.8 * wall) if sig is not None else None
                log = root / f"run{i}.attempt{kills}.log"
                code, signalled = attempt(run_dir, args.steps, delay, sig, log)
                stderr = log.read_text()
                if not signalled:
                    if code != 0:
                        broken = f"an attempt failed (exit {code}): {stderr.strip().splitlines()[-1:]}"
                    break
                kills += 1
                tried += 1
                by_signal[sig.name][0] += 1
                partial = (run_dir / "checkpoint.pt.tmp").exists()
                during_write += partial
                problem = check_after_kill(run_dir, had, stderr)
                if problem is None and code in (0, -signal.SIGKILL, -signal.SIGTERM, -signal.SIGINT, 130, 143):
                    survived += 1
                    by_signal[sig.name][1] += 1
                else:
                    broken = problem or f"exit {code} after {sig.name}: {stderr.strip().splitlines()[-1:]}"
                    break
                step = load_checkpoint(run_dir)["step"] if (run_dir / "checkpoint.pt").exists() else None
                notes.append(f"{sig.name} at {delay:.1f}s -> exit {code}, checkpoint "
                             f"{'none' if step is None else step}{' (mid-write)' if partial else ''}")
            if broken:
                print(f"run {i}: BROKEN: {broken}")
                continue
            if kills:
                resumed += 1
                ok, why = exact(run_dir, reference)
                exact_runs += ok
                print(f"run {i}: {'; '.join(notes)}; finished: {why}")
            else:
                print(f"run {i}: finished before any signal")
        signals = ", ".join(f"{name} {ok}/{n}" for name, (n, ok) in by_signal.items())
        print(f"kills survived: {survived} / {tried} ({signals}; {during_write} during a checkpoint write)")
        print(f"resumes exact: {exact_runs} / {resumed}")


if __name__ == "__main__":
    main()
