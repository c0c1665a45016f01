"""Threads: the same short run with ``run.threads`` auto, 1 and 2, on an idle machine and beside busy processes.

    .venv/bin/python bench/threads.py                         # Pendulum SAC, beside 0, 1 and 2 busy processes
    .venv/bin/python bench/threads.py --busy 2 --spin         # also 2 threads with libgomp's default wait (spinning)
    .venv/bin/python bench/threads.py --set algo.hidden_sizes=[1024,1024] --steps 600
    .venv/bin/python bench/threads.py --demo --busy 0,2       # `make demo`'s training command, whole, timed
    .venv/bin/python bench/threads.py --updates 256,512,1024  # the update alone, 1 and 2 threads, by its size

Each run is a fresh ``softac train PRESET`` process (``--warmup`` random steps, then ``--steps`` steps with updates,
no evaluation until the end); its env steps/s are read from train.csv over the steps with updates, less the first
200 (the first updates' one-off costs). The busy processes are this script's own: single-threaded numpy matmul
loops (OPENBLAS_NUM_THREADS=1) at nice 0, started a second before the runs of their condition and stopped after
them. What else runs on the machine is not this script's to stop: each condition prints the cores /proc/stat found
busy just before its runs (its own busy processes included), so read the ratios beside that figure.

``--waits`` adds runs on 2 threads whose OpenMP threads wait otherwise than softac's default (softac.threads:
a bounded spin), each named by its setting: ``passive`` (``OMP_WAIT_POLICY=PASSIVE``: sleep at once), ``spin=N``
(``GOMP_SPINCOUNT=N``; libgomp's own default is 300000), both in the run's environment, which softac then leaves
alone; ``--spin`` is ``--waits spin=300000``. Beside busy processes each run's row also gives the share of their
cores the busy processes got while it ran (their CPU time over the run's wall time): what a setting takes from
the other work on the machine. ``--demo`` times the whole of ``softac train pendulum --run-dir DIR`` (the preset as `make demo`
trains it, with its default threads, evaluations and checkpoints) in each condition instead.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SETTLE = 200  # steps with updates not timed: the first updates' allocations (and a compile, if any)
BUSY = ("import numpy as np\n"
        "a = np.random.default_rng(0).random((256, 256))\n"
        "while True:\n"
        "    b = a @ a\n")
SPIN = {"GOMP_SPINCOUNT": "300000"}  # libgomp's spin count when OMP_WAIT_POLICY is not set


def wait_env(name: str) -> dict:
    """``passive`` or ``spin=N`` as the environment of a run (see ``--waits``)."""
    if name == "passive":
        return {"OMP_WAIT_POLICY": "PASSIVE"}
    if name.startswith("spin=") and name[5:].isdigit():
        return {"GOMP_SPINCOUNT": name[5:]}
    raise SystemExit(f"--waits: {name!r} is not a wait setting; valid: passive, spin=N (e.g. spin=10000)")


def cpu_seconds(procs: list[subprocess.Popen]) -> float:
    """User + system CPU seconds the busy processes have had so far."""
    total = 0.0
    for p in procs:
        try:
            with open(f"/proc/{p.pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            pass
    return total


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        import platform

        return platform.processor() or "unknown CPU"


def commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent).stdout.strip() or "?"
    except OSError:
        return "?"


def start_busy(n: int) -> list[subprocess.Popen]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    procs = [subprocess.Popen([sys.executable, "-c", BUSY], env=env) for _ in range(n)]
    time.sleep(1.0 if n else 0.0)  # running, and seen as running, before the run samples the load
    return procs


def stop_busy(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def softac_cmd(args, run_dir: Path, threads: str | None) -> list[str]:
    cmd = [sys.executable, "-m", "softac.cli", "train", args.preset, "--run-dir", str(run_dir)]
    if args.demo:
        return cmd + ([f"run.threads={threads}"] if threads else [])
    return cmd + [f"algo.learning_starts={args.warmup}", f"run.total_steps={args.warmup + args.steps}",
                  f"run.threads={threads}", "run.eval_every=1000000000", "run.eval_episodes=1",
                  "run.checkpoint_every=1000000000", f"run.log_every={SETTLE}", "run.progress=false",
                  f"run.seed={args.seed}", *args.set]


def one_run(args, tmp: Path, label: str, threads: str | None, env_extra: dict) -> tuple[float, str]:
    """(env steps/s, or the whole command's seconds with --demo; the threads the run used as config.yaml says)."""
    import yaml

    from softac.log import read_csv

    run_dir = tmp / f"run-{label}-{time.monotonic_ns()}"
    t = time.perf_counter()
    out = subprocess.run(softac_cmd(args, run_dir, threads), env={**os.environ, **env_extra},
                         capture_output=True, text=True)
    wall = time.perf_counter() - t
    if out.returncode:
        raise SystemExit(f"the {label} run failed:\n{out.stderr[-2000:]}")
    used = str(yaml.safe_load((run_dir / "config.yaml").read_text())["run"]["threads"])
    if args.demo:
        return wall, used
    at = {int(r["step"]): r["time"] for r in read_csv(run_dir / "train.csv")}
    start, end = args.warmup + SETTLE, args.warmup + args.steps
    return (end - start) / (at[end] - at[start]), used


def updates(widths: list[int], rounds: int, n: int) -> None:
    """SAC's update alone (BipedalWalker's sizes: 24 observations, 4 actions, batch 256) at each width, on 1 and 2
    threads in turn, ``rounds`` bursts of ``n`` updates each: alternating bursts keep a load that comes and goes
    from favouring one count. Prints ms per update (the median burst) and 2 threads' speed-up, beside the update's
    size as ``run.threads: auto`` counts it."""
    import gymnasium as gym
    import numpy as np
    import torch
    from types import SimpleNamespace

    from softac.algos.sac import SACLearner
    from softac.config import SACConfig
    from softac.threads import MACS_PER_EXTRA_THREAD, update_macs

    space = gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (24,), np.float32)})
    b = 256
    batch = SimpleNamespace(obs={"state": torch.randn(b, 24)}, next_obs={"state": torch.randn(b, 24)},
                            action=torch.rand(b, 4) * 2 - 1, reward=torch.randn(b), discount=torch.full((b,), .99))
    print(f"| hidden | MAC/update (auto's size; one more thread per {MACS_PER_EXTRA_THREAD:.0e}) | 1 thread, ms | "
          f"2 threads, ms | 2 / 1 speed |\n|---|---|---|---|---|")
    for w in widths:
        cfg = SACConfig(hidden_sizes=(w, w), batch_size=b)
        agent = SACLearner(cfg, space, 4)
        times = {1: [], 2: []}
        for r in range(rounds):
            for t in ((1, 2) if r % 2 == 0 else (2, 1)):
                torch.set_num_threads(t)
                for _ in range(max(n // 5, 2)):
                    agent.update(batch)
                start = time.perf_counter()
                for _ in range(n):
                    agent.update(batch)
                times[t].append((time.perf_counter() - start) / n * 1e3)
        one, two = (sorted(times[t])[rounds // 2] for t in (1, 2))
        print(f"| {w}x{w} | {update_macs(agent, cfg, space):.1e} | {one:.2f} | {two:.2f} | {one / two:.2f}x |",
              flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="pendulum")
    p.add_argument("--steps", type=int, default=2000, help="env steps with updates per run (after the warm-up)")
    p.add_argument("--warmup", type=int, default=1000, help="random-action steps before updates start")
    p.add_argument("--busy", default="0,1,2", help="the conditions: how many busy processes run beside, comma-separated")
    p.add_argument("--threads", default="auto,1,2", help="the run.threads settings compared, comma-separated")
    p.add_argument("--spin", action="store_true", help="also 2 threads with libgomp's default (spinning) wait")
    p.add_argument("--waits", default="", help="also 2 threads with these waits, comma-separated: passive, spin=N")
    p.add_argument("--repeats", type=int, default=1, help="runs per setting and condition (the median is shown)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--demo", action="store_true", help="time the preset's whole training command (as `make demo`) "
                   "with its default threads instead")
    p.add_argument("--set", action="append", default=[], help="an override for every run, e.g. algo.hidden_sizes=[1024,1024]")
    p.add_argument("--updates", default="", help="instead: the SAC update alone on 1 and 2 threads at these hidden "
                   "widths, comma-separated (e.g. 256,1024)")
    p.add_argument("--rounds", type=int, default=6, help="--updates: alternating bursts per thread count")
    args = p.parse_args(argv)
    from softac.threads import busy_cores, usable_cores

    if args.updates:
        print(f"{cpu_model()}, {usable_cores()} cores, commit {commit()}, cores busy now: {busy_cores(window_s=0.5)[0]:.1f}")
        updates([int(w) for w in args.updates.split(",")], args.rounds, args.steps // 20)
        return 0

    settings = [(None, "default", {})] if args.demo else [(t, t, {}) for t in args.threads.split(",")]
    waits = [w for w in args.waits.split(",") if w] + (["spin=300000"] if args.spin else [])
    if not args.demo:
        settings += [("2", f"2 {w}", wait_env(w)) for w in dict.fromkeys(waits)]
        if waits:  # the plain 2-thread setting is softac's own wait: say so beside the others
            from softac.threads import SPIN_COUNT

            settings = [(t, f"2, spin={SPIN_COUNT} (softac's)" if label == "2" else label, env)
                        for t, label, env in settings]
    conditions = [int(b) for b in args.busy.split(",")]
    unit = "s for the whole command" if args.demo else "env steps/s"
    print(f"{cpu_model()}, {usable_cores()} cores, commit {commit()}, {args.preset}"
          + ("" if args.demo else f" ({args.warmup} warm-up + {args.steps} steps with updates"
             + (f"; {' '.join(args.set)}" if args.set else "") + ")") + f", {unit}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n_busy in conditions:
            procs = start_busy(n_busy)
            try:
                busy, _ = busy_cores(window_s=0.5)
                results = {label: [] for _, label, _ in settings}
                used = {}
                for r in range(args.repeats):
                    order = settings[r % len(settings):] + settings[:r % len(settings)]
                    for threads, label, extra in order:
                        cpu, t = cpu_seconds(procs), time.perf_counter()
                        figure, used[label] = one_run(args, Path(tmp), label, threads, extra)
                        share = (cpu_seconds(procs) - cpu) / (time.perf_counter() - t) / n_busy if n_busy else None
                        results[label].append(figure)
                        print(f"  beside {n_busy}: {label:>7} ({used[label]} threads): {figure:.1f}"
                              + (f"  (the busy processes got {share:.0%} of their cores)" if share is not None
                                 else ""), flush=True)
            finally:
                stop_busy(procs)
            rows.append((n_busy, busy, {k: statistics.median(v) for k, v in results.items()}, used))
    labels = [label for _, label, _ in settings]
    head = "| busy processes beside | cores busy at start |" + "".join(
        f" {'run.threads=' + k if k != 'default' else 'default threads'} |" for k in labels)
    ratio = "auto" in labels and any(k != "auto" and not k.startswith("2 ") for k in labels)
    print("\n" + head + (" auto / best fixed |" if ratio else ""))
    print("|---|---|" + "---|" * (len(labels) + ratio))
    worst = None
    for n_busy, busy, med, used in rows:
        cells = "".join(f" {med[k]:.1f}" + (f" ({used[k]})" if k in ("auto", "default") else "") + " |"
                        for k in labels)
        line = f"| {n_busy} | {busy:.1f} |{cells}"
        if ratio:
            best = max(med[k] for k in labels if k != "auto" and not k.startswith("2 "))
            worst = min(worst if worst is not None else 9.9, med["auto"] / best)
            line += f" {med['auto'] / best:.2f} |"
        print(line)
    if args.demo and len(rows) > 1 and rows[0][0] == 0:
        for n_busy, _, med, _ in rows[1:]:
            print(f"beside {n_busy}: {med['default'] / rows[0][2]['default']:.2f}x the idle time")
    if worst is not None:
        print(f"auto is at least {worst:.2f} of the best fixed choice in every condition")
    return 0


if __name__ == "__main__":
    sys.exit(main())
