"""Where one SAC update's time goes (docs/notes/benchmarks-log-2026-12.md, "Speed (SAC, CPU)"): op count and profile, two updates
in two threads, the critic and actor passes at B and 2B rows, and SAC+HER's per-step parts on parking-v0.

    .venv/bin/python bench/update_anatomy.py                 # all four, 1 thread
    .venv/bin/python bench/update_anatomy.py --only threads  # one of: ops, threads, rows, parking
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import torch

from softac.algos.common import obs_to_tensor
from softac.algos.sac import SACLearner
from softac.config import SACConfig, load_config


def bipedal_sac() -> SACLearner:
    space = gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (24,), np.float32)})
    return SACLearner(SACConfig(hidden_sizes=(256, 256), batch_size=256), space, 4)


def batch(b: int = 256):
    return SimpleNamespace(obs={"state": torch.randn(b, 24)}, next_obs={"state": torch.randn(b, 24)},
                           action=torch.rand(b, 4) * 2 - 1, reward=torch.randn(b), discount=torch.full((b,), .99))


def ms(f, n: int) -> float:
    for _ in range(max(n // 10, 5)):
        f()
    t = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t) / n * 1e3


def ops(n: int) -> None:
    from torch.profiler import ProfilerActivity, profile

    agent, b = bipedal_sac(), batch()
    ms(lambda: agent.update(b), 20)
    with profile(activities=[ProfilerActivity.CPU]) as p:
        for _ in range(n):
            agent.update(b)
    ev = p.key_averages()
    print(f"aten ops per update (nested included): {sum(e.count for e in ev if e.key.startswith('aten::')) / n:.0f}")
    print(ev.table(sort_by="self_cpu_time_total", row_limit=15))


def threads(n: int) -> None:
    agents, b = [bipedal_sac(), bipedal_sac()], batch()
    alone = ms(lambda: agents[0].update(b), n)
    run = lambda a: [a.update(b) for _ in range(n)]
    ts = [threading.Thread(target=run, args=(a,)) for a in agents]
    t = time.perf_counter()
    [x.start() for x in ts]
    [x.join() for x in ts]
    both = (time.perf_counter() - t) / n * 1e3
    print(f"one learner: {alone:.2f} ms/update; two in two threads: {both:.2f} ms/update each, "
          f"throughput {2 * alone / both:.2f}x of one")


def rows(n: int) -> None:
    agent = bipedal_sac()
    for b in (256, 512):
        o, a = {"state": torch.randn(b, 24)}, torch.rand(b, 4)

        def critic():
            agent.critic(o, a).sum().backward()

        def actor_fb():
            x, lp = agent.actor.sample(o)
            (x.sum() + lp.sum()).backward()

        def actor_f():
            with torch.no_grad():
                agent.actor.sample(o)
        print(f"{b} rows: critic ensemble fwd+bwd {ms(critic, n):.3f} ms, actor fwd+bwd {ms(actor_fb, n):.3f} ms, "
              f"actor no-grad fwd {ms(actor_f, n):.3f} ms")


def parking(n: int) -> None:
    from softac.train.loop import Trainer

    cfg = load_config("parking-sac-her", ["run.threads=1"])
    tr = Trainer(cfg, Path(tempfile.mkdtemp()) / "run")
    c, rng = tr.collector, np.random.default_rng(0)
    c.reset(0)
    step = lambda: c.step(rng.uniform(-1, 1, (1, 2)).astype(np.float32))
    print(f"env step + buffer add {ms(step, 1500):.3f} ms; HER sample {ms(tr.buffer.sample, n):.3f} ms; "
          f"action {ms(lambda: tr.algo.act(obs_to_tensor(c.obs, tr.device)), n):.3f} ms; ", end="")
    b = tr.buffer.sample()
    print(f"update {ms(lambda: tr.algo.update(b), n):.3f} ms  (precision {cfg.algo.precision})")
    tr.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", choices=["ops", "threads", "rows", "parking"])
    p.add_argument("--n", type=int, default=300, help="repetitions per timing")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    for name, f in (("ops", lambda: ops(20)), ("threads", lambda: threads(args.n)), ("rows", lambda: rows(args.n)),
                    ("parking", lambda: parking(args.n))):
        if args.only in (None, name):
            f()


if __name__ == "__main__":
    main()
