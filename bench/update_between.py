"""One SAC update timed after each kind of work in between, interleaved in one process: what the loop's work
between two updates costs the next update.

    .venv/bin/python bench/update_between.py                      # TQC's single-source step, 1 thread
    .venv/bin/python bench/update_between.py --critic ensemble --threads 2

Before each timed update one of: nothing (back to back), a write of 8 MB (more than this CPU's L2, a share of its
L3), one BipedalWalker env step with the learner's action (what the loop does), or a 1 ms sleep (the core idles, as
it does while a 2-thread run's second thread waits). Kinds alternate in bursts, their order reversed every other
round, so drift in the machine's speed reaches all alike; the figure is each kind's median ms per update. The
learner is bench/update_pair.py's (``make_learner``: ``algo.compile: on``, BipedalWalker's sizes, batch 256).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

KINDS = ("back to back", "write 8 MB", "env step + act", "sleep 1 ms")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--critic", choices=["quantile", "ensemble"], default="quantile")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--burst", type=int, default=40, help="updates per kind and round")
    args = p.parse_args(argv)
    if min(args.threads, args.rounds, args.burst) <= 0:
        raise SystemExit("--threads, --rounds and --burst: positive integers")
    import gymnasium as gym
    import numpy as np
    import torch

    from update_pair import make_learner

    sac, buf = make_learner("single-source", args.critic, threads=args.threads)
    print(f"{type(sac._step).__name__}, {args.critic} critics, {args.threads} threads", flush=True)
    env = gym.make("BipedalWalker-v3")
    state = {"obs": env.reset(seed=0)[0]}
    block = np.zeros(2 ** 20)  # 8 MB of float64

    def between(kind: str) -> None:
        if kind == "write 8 MB":
            block[:] = 1.0
        elif kind == "env step + act":
            action = sac.act({"obs": torch.as_tensor(state["obs"], dtype=torch.float32)[None]})
            obs, _, terminated, truncated, _ = env.step(np.asarray(action[0]))
            state["obs"] = env.reset()[0] if terminated or truncated else obs
        elif kind == "sleep 1 ms":
            time.sleep(0.001)

    for _ in range(30):  # the compile, the first allocations
        sac.update(buf.sample())
    times: dict[str, list[float]] = {k: [] for k in KINDS}
    for r in range(args.rounds):
        for kind in KINDS if r % 2 == 0 else KINDS[::-1]:
            burst = []
            for _ in range(args.burst):
                between(kind)
                batch = buf.sample()
                t = time.perf_counter()
                sac.update(batch)
                burst.append(time.perf_counter() - t)
            times[kind].append(statistics.median(burst) * 1e3)
    base = statistics.median(times[KINDS[0]])
    for kind in KINDS:
        med = statistics.median(times[kind])
        print(f"{kind:15s} {med:6.2f} ms per update ({med / base:.3f} of back to back)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
