"""Two SAC updates side by side in one process: ms per update of each, alternating bursts (1 thread by default).

    .venv/bin/python bench/update_pair.py                                 # TQC: single-source step vs hand-written
    .venv/bin/python bench/update_pair.py --critic ensemble --sides single-source,crossq   # SAC's expected critics
    .venv/bin/python bench/update_pair.py --sides crossq,single-source --hidden 400,300   # CrossQ vs TQC, compiled

The learners are built as a run builds them (``algo.compile: on``, ``algo.precision: auto``), at BipedalWalker's
sizes (24 observations, 4 actions, batch 256) on a replay of random transitions. Sides: ``single-source`` (the pure
step, ``softac.algos.sac_step``), ``hand-written`` (``softac.fast.sac``), ``crossq`` (the pure step with
``algo.crossq=true algo.policy_delay=3 algo.adam_beta1=0.5``). It times the update alone, not the loop around it:
bench/speed.py --gate times the whole loop.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))


def alternating_bursts(learners: dict, rounds: int, burst: int) -> dict[str, float]:
    """Median ms per update of each ``{side: (learner, replay)}``, over ``rounds`` bursts of ``burst`` updates, the
    sides' order reversed every other round, after 20 untimed updates each (the compile, the first allocations)."""
    for learner, buf in learners.values():
        for _ in range(20):
            learner.update(buf.sample())
    sides = list(learners)
    times = {side: [] for side in sides}
    for r in range(rounds):
        for side in (sides if r % 2 == 0 else sides[::-1]):
            learner, buf = learners[side]
            t = time.perf_counter()
            for _ in range(burst):
                learner.update(buf.sample())
            times[side].append((time.perf_counter() - t) / burst * 1e3)
    return {side: statistics.median(v) for side, v in times.items()}


def make_learner(side: str, critic: str = "quantile", hidden: tuple[int, ...] = (256, 256), threads: int = 1,
                 package: str = "softac"):
    """``(learner, replay)`` for one side, built as a run builds it (``algo.compile: on``, ``algo.precision:
    auto``, denormals flushed, BipedalWalker's sizes, batch 256) on a replay of random transitions and compiled;
    ``package``: the softac to build it from (bench/update_ab.py's older commit is another)."""
    import importlib

    import torch

    from speed import _filled_buffer

    fast = importlib.import_module(f"{package}.fast")
    SACLearner = importlib.import_module(f"{package}.algos.sac").SACLearner
    SACConfig = importlib.import_module(f"{package}.config").SACConfig

    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)  # as a run does (run.flush_denormal): denormal Adam moments slow every op
    tqc = dict(critic="quantile", n_quantiles=25, top_quantiles_to_drop=2) if critic == "quantile" else {}
    crossq = dict(crossq=True, policy_delay=3, adam_beta1=0.5) if side == "crossq" else {}
    cfg = SACConfig(hidden_sizes=hidden, batch_size=256, lr_actor=1e-5, lr_critic=1e-5, lr_alpha=1e-5,
                    learn_alpha=True, compile="on", **tqc, **crossq)
    fast.HAND_WRITTEN.difference_update({"sac", "tqc"})  # ("sac": where an older commit's SAC had one too)
    if side == "hand-written":
        fast.HAND_WRITTEN.add("tqc")
    space, buf = _filled_buffer(cfg)
    torch.manual_seed(0)
    learner = SACLearner(cfg, space, 4)
    learner.compile_update(10 ** 9)
    return learner, buf


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--critic", choices=["quantile", "ensemble"], default="quantile")
    p.add_argument("--sides", default="single-source,hand-written")
    p.add_argument("--hidden", default="256,256")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--burst", type=int, default=50, help="updates per timed burst")
    args = p.parse_args(argv)
    sides = args.sides.split(",")
    bad = [s for s in sides if s not in ("single-source", "hand-written", "crossq")]
    if bad:
        raise SystemExit(f"--sides: {bad[0]!r} is not a side; valid: single-source, hand-written, crossq")
    if "hand-written" in sides and args.critic != "quantile":
        raise SystemExit("--sides hand-written: only TQC (--critic quantile) has a hand-written update now")
    hidden = tuple(int(h) for h in args.hidden.split(","))
    learners = {side: make_learner(side, args.critic, hidden, args.threads) for side in sides}
    for side, (learner, _) in learners.items():
        print(f"{side}: {type(learner._step).__name__}", flush=True)
    med = alternating_bursts(learners, args.rounds, args.burst)
    for side in sides:
        print(f"{side:>14}: {med[side]:.2f} ms per update (median of {args.rounds} bursts of {args.burst})")
    if len(sides) == 2:
        print(f"{sides[1]} / {sides[0]} time: {med[sides[1]] / med[sides[0]]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
