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

``--compare K`` and ``--sweep K`` fire at the commands that run many trainings instead: ``softac compare`` (two
learners, two runs at a time) and ``softac sweep --jobs 2`` (journal storage), each SIGKILLed K times at a random
moment, its parent process or one of its runs / workers, and started again with the same command until it exits 0.
Then every run must have finished once: each log's steps strictly increasing (episodes.csv's not decreasing), the
last at the run's total, every sweep trial's settings complete once, and the table naming each run once.

    .venv/bin/python bench/kill_resume_soak.py --runs 0 --compare 3 --sweep 3 --steps 1500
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


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux's /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def fire(cmd: list[str], log: Path, delay: float | None, rnd: random.Random, pick_child) -> tuple[int, str]:
    """Start ``cmd``; after ``delay`` seconds SIGKILL the parent or one of the processes ``pick_child(parent)``
    lists (chosen at random), then wait for the parent. (exit code, what was killed)."""
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=ENV)
        try:
            return proc.wait(timeout=delay), "nothing"
        except subprocess.TimeoutExpired:
            pass
        targets = pick_child(proc.pid)
        if targets and rnd.random() < 0.7:
            victim = rnd.choice(targets)
            what = "a child"
        else:
            victim, what = proc.pid, "the parent"
        try:
            os.kill(victim, signal.SIGKILL)
        except ProcessLookupError:
            what = "nothing (it had ended)"
        try:
            return proc.wait(timeout=600), what
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait(), what + ", then the parent (it hung)"


def check_run_logs(run_dir: Path, total: int) -> str | None:
    """What is duplicated, missing or out of order in a finished run's logs (None: nothing)."""
    for name in ("train.csv", "eval.csv", "episodes.csv"):
        path = run_dir / name
        if not path.exists():
            return f"{path} is missing"
        steps = [float(r["step"]) for r in csv.DictReader(open(path, newline=""))]
        ordered = all(a < b for a, b in zip(steps, steps[1:])) if name != "episodes.csv" else \
            all(a <= b for a, b in zip(steps, steps[1:]))
        if not ordered:
            return f"{path} has steps duplicated or out of order"
        if name != "episodes.csv" and (not steps or steps[-1] != total):
            return f"{path} ends at step {steps[-1] if steps else None}, not {total}"
    if not (run_dir / "final_eval.txt").exists():
        return f"{run_dir} has no final_eval.txt"
    return None


def soak_many(kind: str, kills: int, steps: int, root: Path, rnd: random.Random) -> None:
    """``softac compare`` or ``softac sweep`` SIGKILLed ``kills`` times and rerun until it finishes."""
    import yaml

    tiny = {"algo.hidden_sizes": [16, 16], "algo.batch_size": 16, "algo.learning_starts": 200, "run.threads": 1,
            "run.total_steps": steps, "run.checkpoint_every": 250, "run.log_every": 250, "run.eval_every": 500,
            "run.eval_episodes": 1, "buffer.capacity": 5000, "algo.compile": "off"}
    out = root / kind
    if kind == "compare":
        spec = {"compare": {"seeds": [0], "out_dir": str(out), "overrides": tiny,
                            "learners": {"sac": {"preset": "pendulum"}, "td3": {"preset": "pendulum-td3"}}}}
        path = root / "compare.yaml"
        cmd = [sys.executable, "-m", "softac.cli", "compare", str(path), "--jobs", "2"]
        pick = children
    else:
        nested: dict = {}
        for key, value in tiny.items():
            section, name = key.split(".")
            nested.setdefault(section, {})[name] = value
        spec = {"extends": "pendulum", **nested, "run": {**nested["run"], "progress": False},
                "sweep": {"space": {"algo.lr_actor": {"loguniform": [1e-4, 1e-2]}}, "seeds": [0], "n_trials": 4,
                          "sampler": "random", "pruner": "none", "out_dir": str(out), "storage": "journal"}}
        path = root / "sweep.yaml"
        cmd = [sys.executable, "-m", "softac.cli", "sweep", str(path), "--jobs", "2"]
        pick = lambda pid: [c for c in children(pid) if c != pid]  # its --worker processes
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    t0 = time.perf_counter()
    notes, attempts = [], 0
    while True:
        delay = rnd.uniform(3.0, 25.0) if attempts < kills else None
        code, what = fire(cmd, root / f"{kind}.attempt{attempts}.log", delay, rnd, pick)
        attempts += 1
        if delay is None:
            break
        notes.append(f"killed {what} at {delay:.1f}s -> exit {code}")
        if code == 0 and what == "nothing":
            break
    tail = (root / f"{kind}.attempt{attempts - 1}.log").read_text().strip().splitlines()[-1:]
    if code != 0:
        print(f"{kind}: BROKEN: the last attempt exited {code}: {tail}; {'; '.join(notes)}")
        return
    if kind == "compare":
        runs = sorted(out.glob("*/seed0"))
        problems = [p for p in (check_run_logs(d, steps) for d in runs) if p]
        if len(runs) != 2:
            problems.append(f"{len(runs)} runs in {out}, not 2")
        lines = (out / "comparison.md").read_text().splitlines()
        start = next(i for i, line in enumerate(lines) if line.startswith("|"))
        table = [line for line in lines[start:] if line.startswith("|")]
        table = table[:next((i for i, line in enumerate(lines[start:]) if not line.startswith("|")), len(table))]
        rows = [line for line in table if line.startswith(("| sac |", "| td3 |"))]
        if len(rows) != 2:
            problems.append(f"the table of comparison.md names the learners in {len(rows)} rows, not 2")
    else:
        import optuna

        storage = optuna.storages.JournalStorage(
            optuna.storages.journal.JournalFileBackend(str(out / "sweep.journal")))
        trials = optuna.load_study(study_name="sweep", storage=storage).get_trials()
        complete = [t for t in trials if t.state.name == "COMPLETE"]
        roots = [t.user_attrs.get("resumes", t.number) for t in complete]
        problems = [p for p in (check_run_logs(out / "trials" / f"{r:03d}" / "seed0", steps) for r in roots) if p]
        if len(complete) != 4 or len(set(roots)) != 4:
            problems.append(f"{len(complete)} complete trials over {len(set(roots))} run directories, not 4")
        running = [t.number for t in trials if t.state.name == "RUNNING"]
        if running:
            problems.append(f"trials {running} are left running")
    wall = time.perf_counter() - t0
    verdict = "nothing duplicated or missing" if not problems else "BROKEN: " + "; ".join(problems)
    print(f"{kind}: {'; '.join(notes) or 'no kill'}; finished after {attempts} attempts in {wall:.0f}s: {verdict}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--kills", type=int, default=5, help="signals per run at most, then it runs to the end")
    p.add_argument("--seed", type=int, default=0, help="seeds the signal times and kinds")
    p.add_argument("--keep", help="folder for the runs (default: a temporary one)")
    p.add_argument("--compare", type=int, default=0, metavar="K", help="SIGKILL `softac compare` K times")
    p.add_argument("--sweep", type=int, default=0, metavar="K", help="SIGKILL `softac sweep --jobs 2` K times")
    args = p.parse_args()
    rnd = random.Random(args.seed)
    from softac.train.checkpoint import load_checkpoint

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.keep or tmp)
        root.mkdir(parents=True, exist_ok=True)
        for kind, kills in (("compare", args.compare), ("sweep", args.sweep)):
            if kills:
                soak_many(kind, kills, args.steps, root, rnd)
        if not args.runs:
            return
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
