"""The gate of each update written once, inside one training run: the single-source step and the hand-written update
take turns on the same learner, in bursts, and each burst's whole-loop time per env step is charged to its side.

    .venv/bin/python bench/gate_inprocess.py --threads 2 --burst 4 --skip 1   # TQC, BipedalWalker-v3
    .venv/bin/python bench/gate_inprocess.py --threads 1                      # bursts of 250 updates

Why: on this machine two fresh processes running the same side differ by up to 30 % in whole-loop steps/s (where
their buffers land, which core their threads get), so ``bench/speed.py --gate``'s alternation of fresh processes
needs more pairs than fit in a sitting to see a 3 % gap. Here one process runs ``softac.train.train`` on
bench/speed.py's settings; once the learner is built, both updates are built over its tensors (the same master
weights, Adam state and replay, so the run learns one trajectory) and compiled, and a switch takes its
``_step``'s place. It hands every call (one update) to one side for ``--burst`` calls, then to the other. The time
from one call's start to the next one's is that call's update plus the loop's work until the next update (the env
step, acting, replay, logging), so each side is charged the loop it runs in. Each update's own time is kept too,
and after the run both sides run back to back on the run's last batches, so the update inside the loop and the
update alone are timed in one process (minutes apart, though: on a machine whose speed drifts, bench/update_between.py
interleaves them instead). A burst's first ``--skip`` intervals are dropped (the
other side's kernels and buffers leave the caches then). Short bursts (``--burst 4 --skip 1``, ~1,000 pairs in
8,000 steps) see the machine alike on both sides; long ones (250) also show how the caches behave over a burst.
PPO's single-source step passed this gate (0.987 at 2 threads, 1.009 at 1; BENCHMARKS.md) and SAC's with expected
critics (0.974, 0.986), and their hand-written steps were deleted then, so TQC is the one variant left to gate.
The ratio is the median, over neighbouring pairs of bursts, of hand-written time / single-source time, with its
quartiles: above 1 the single-source step is faster.
"""

from __future__ import annotations

import argparse
import statistics
from collections import deque
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import torch  # noqa: E402

import speed  # noqa: E402  (bench/speed.py: its settings and configs)
from softac.learners import LEARNERS  # noqa: E402

SIDES = ("single-source", "hand-written")


class Alternating:
    """Stands in for a learner's ``_step``: each call goes to the side whose turn it is, ``burst`` calls a turn,
    and every interval between calls (wall and this process's CPU clock) is recorded against the side that ran the
    call that opened it."""

    def __init__(self, updates: dict, burst: int, keep: int = 64):
        self.updates, self.burst, self.calls = updates, burst, 0
        self.intervals: dict[str, list[list[tuple[float, float]]]] = {side: [] for side in updates}
        self.inside: dict[str, list[float]] = {side: [] for side in updates}  # each update's own wall time
        self.batches = deque(maxlen=keep)  # the last ``keep`` batches, for the updates back to back after the run
        self._last: tuple[str, float, float] | None = None

    def __call__(self, batch):
        wall, cpu = time.perf_counter(), time.process_time()
        side = SIDES[(self.calls // self.burst) % 2]
        if self._last is not None:
            prev, w0, c0 = self._last
            self.intervals[prev][-1].append((wall - w0, cpu - c0))
        if self.calls % self.burst == 0:
            self.intervals[side].append([])
        self.calls += 1
        self._last = (side, wall, cpu)
        self.batches.append(batch)
        metrics = self.updates[side](batch)
        self.inside[side].append(time.perf_counter() - wall)
        return metrics

    def back_to_back(self, rounds: int = 8, burst: int = 50) -> dict[str, float]:
        """Median ms per update of each side run back to back on the kept batches (no env, acting or replay in
        between), bursts alternating, in this process after the run: the update alone, beside its time inside."""
        times = {side: [] for side in SIDES}
        for r in range(rounds):
            for side in SIDES if r % 2 == 0 else SIDES[::-1]:
                t = time.perf_counter()
                for i in range(burst):
                    self.updates[side](self.batches[i % len(self.batches)])
                times[side].append((time.perf_counter() - t) / burst * 1e3)
        return {side: statistics.median(v) for side, v in times.items()}


def install(learner_class, burst: int, holder: list) -> None:
    """Replace ``learner_class.compile_update`` (which the loop calls once the learner is built): build and
    compile both sides over the learner and put the switch in its ``_step``."""
    def compile_both(self, total_updates=None):
        entry = LEARNERS[self.cfg.name]
        updates = {"single-source": entry.step_class(self), "hand-written": entry.hand_written_class(self)}
        for side, update in updates.items():
            if not update.fits(self):
                raise SystemExit(f"the {side} update does not fit this learner")
            update.compile(strict=True)
        self._step = Alternating(updates, burst)
        holder.append(self._step)
        return True

    learner_class.compile_update = compile_both


def burst_means(bursts: list[list[tuple[float, float]]], skip: int, drop: int) -> list[tuple[float, float]]:
    """Each burst's mean interval (the first ``drop`` bursts and each burst's first ``skip`` intervals left out),
    as (wall, CPU) ms per env step (one update an env step); a burst cut short by the run's end is left out too."""
    full = max(len(b) for b in bursts)
    kept = [b[skip:] for b in bursts[drop:] if len(b) == full]
    return [(sum(w for w, _ in b) / len(b) * 1e3, sum(c for _, c in b) / len(b) * 1e3) for b in kept]


def quartiles(xs: list[float]) -> tuple[float, float, float]:
    q = statistics.quantiles(xs, n=4) if len(xs) > 1 else [xs[0]] * 3
    return q[0], statistics.median(xs), q[2]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algo", default="tqc", choices=["tqc"], help="the variant with a hand-written update: TQC")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--steps", type=int, default=8000, help="env steps with updates")
    p.add_argument("--warmup", type=int, default=1000, help="random-action steps before updates start")
    p.add_argument("--burst", type=int, default=250, help="updates a turn")
    p.add_argument("--skip", type=int, default=5, help="intervals dropped at a burst's start")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if min(args.steps, args.threads, args.burst) <= 0 or args.skip < 0:
        raise SystemExit("--steps, --threads and --burst: positive integers; --skip: 0 or more")
    args.env = "BipedalWalker-v3"
    args.compile, args.precision = "on", speed.SACConfig().precision
    torch.set_num_threads(args.threads)

    from softac.algos.sac import SACLearner as learner_class
    burst, skip = args.burst, args.skip
    if skip >= burst:
        raise SystemExit(f"--skip {skip}: must be below the burst ({burst} calls)")
    holder: list[Alternating] = []
    install(learner_class, burst, holder)
    print(f"torch {torch.__version__}, {args.threads} threads, {args.env}, {args.algo}, {args.steps} env steps, "
          f"bursts of {burst} calls; {speed.load()}", flush=True)
    t = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        speed.train(speed.softac_config(args, args.precision, run_dir), force=True, run_dir=run_dir)
    switch = holder[0]
    means = {side: burst_means(switch.intervals[side], skip, drop=1) for side in SIDES}
    for side in SIDES:
        wall, cpu = (statistics.median(m[i] for m in means[side]) for i in (0, 1))
        print(f"{side:13s} {1e3 / wall:8.1f} env steps/s wall, {1e3 / cpu:8.1f} per CPU-second "
              f"(median of {len(means[side])} bursts)")
    # Each single-source burst against the hand-written burst after it: pairs of neighbours see the same machine.
    pairs = list(zip(means["single-source"], means["hand-written"]))
    wall_q = quartiles([h[0] / s[0] for s, h in pairs])
    cpu_q = quartiles([h[1] / s[1] for s, h in pairs])
    alone = switch.back_to_back()
    for side in SIDES:
        inside = switch.inside[side][len(switch.inside[side]) // 8:]  # past the compile and the first bursts
        print(f"{side:13s} update inside the loop {statistics.median(inside) * 1e3:6.2f} ms, back to back after it "
              f"{alone[side]:6.2f} ms")
    print(f"gate {args.algo} {args.threads} threads, in one process: single-source / hand-written = "
          f"{wall_q[1]:.3f} wall (quartiles {wall_q[0]:.3f}-{wall_q[2]:.3f} over {len(pairs)} burst pairs), "
          f"{cpu_q[1]:.3f} CPU time  ({time.perf_counter() - t:.0f} s; {speed.load()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
