"""Speed of recurrent SAC: whole-loop env steps/s of LSTM SAC against MLP SAC, side by side in one run.

    .venv/bin/python bench/recurrent_speed.py                   # PendulumNoVel, 300 timed steps each, 1 thread
    .venv/bin/python bench/recurrent_speed.py --steps 1000 --env Hopper-v5
    .venv/bin/python bench/recurrent_speed.py --env Hopper-v5 --windows 16 --length 32   # hopper-novel-lstm's batch

Both learners run softac's real training loop (``softac.train.train``) on the same velocity-masked task with the
same batch in transitions: the LSTM SAC takes 32 windows of L = 64 steps (2048 transitions, zero start, no burn-in;
``--windows``/``--length`` set another, e.g. a preset's), the MLP SAC as many transitions; 256x256 heads, lr 3e-4,
one gradient step per env step. Only the steps after the warm-up (random actions, no updates) are timed; the runs
alternate (MLP, LSTM, LSTM, MLP, ...) so machine noise hits both alike, and the ratio is of the medians. Issue 23's
goal: the LSTM's steps/s >= 0.33 of the MLP's.

It then times the LSTM update alone (``SAC.update`` on sampled windows) against its recurrent floor: the passes of
the LSTM layer one update needs (target critic, actor at s', critic, critic after its step, actor: 5 forwards, of
which the critic's and the actor's loss take a backward each) on the same [windows, L + 1] inputs, with everything else
(encoders, heads, losses, Adam) left out. The load average is printed with every run: on a shared machine identical
runs differ by up to 2x, so read the ratio, not the absolute rates.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from softac.config import load_config
from softac.log import read_csv
from softac.train import train

WINDOWS, LENGTH = 32, 64  # issue 23's goal setting: 32 windows of 64 steps


def load() -> str:
    return "load %.1f/%.1f/%.1f" % os.getloadavg()


def overrides(args, memory: bool) -> list[str]:
    common = [f"env.id={args.env}", "env.pomdp.mask=velocities", f"algo.learning_starts={args.warmup}",
              f"run.total_steps={args.warmup + args.steps}", "run.eval_every=1000000000", "run.eval_episodes=1",
              "run.checkpoint_every=1000000000", f"run.log_every={args.steps}", "run.progress=false",
              f"run.seed={args.seed}", "algo.lr_actor=3e-4", "algo.lr_critic=3e-4", "algo.lr_alpha=3e-4",
              "algo.hidden_sizes=[256,256]", f"buffer.capacity={max(10_000, 2 * (args.warmup + args.steps))}"]
    if memory:
        return common + ["algo.memory=lstm", f"algo.memory_hidden={args.memory_hidden}",
                         f"algo.sequence_length={args.length}", f"algo.batch_size={args.windows}"]
    return common + [f"algo.batch_size={args.windows * args.length}"]


def timed_run(args, memory: bool) -> float:
    """Env steps/s of the steps after the warm-up, from the run's own train.csv."""
    with tempfile.TemporaryDirectory() as d:
        cfg = load_config("pendulum", overrides(args, memory))
        train(cfg, run_dir=Path(d) / "run")
        rows = read_csv(Path(d) / "run" / "train.csv")
        t0 = next(float(r["time"]) for r in rows if int(float(r["step"])) >= args.warmup) if len(rows) > 1 else 0.0
        last = rows[-1]
        # log_every = steps: the first row is the warm-up's end, the last the run's.
        return args.steps / max(float(last["time"]) - t0, 1e-9) if len(rows) > 1 else float(last["steps_per_s"])


def update_and_floor(args) -> tuple[float, float]:
    """Milliseconds of one LSTM SAC update on sampled windows, and of its LSTM passes alone."""
    from softac.algos import make_algo
    from softac.buffers import make_replay
    from softac.envs.make import env_spec

    cfg = load_config("pendulum", overrides(args, True))
    spec = env_spec(cfg.env)
    algo = make_algo(cfg.algo, spec.observation_space, spec.action_dim)
    buf = make_replay(spec, 20_000, cfg.algo.gamma, args.windows, sequences=algo.replay_sequences)
    rng = np.random.default_rng(0)
    dim = spec.observation_space["obs"].shape[0]
    for t in range(10_000):
        obs = {"obs": rng.normal(size=(1, dim)).astype(np.float32)}
        buf.add(obs, rng.uniform(-1, 1, (1, spec.action_dim)), rng.normal(size=1), obs, np.zeros(1))
        if t % 200 == 199:
            buf.end_episodes(np.ones(1, bool))
    batches = [buf.sample() for _ in range(args.updates)]
    for b in batches[:5]:
        algo.update(b)
    t = time.perf_counter()
    for b in batches:
        algo.update(b)
    update_ms = (time.perf_counter() - t) / len(batches) * 1e3
    rnn = algo.actor.encoder.rnn
    x = torch.randn(args.windows, args.length + 1, rnn.input_size)

    def passes():
        outs = [rnn(x)[0] for _ in range(5)]
        (outs[2].sum() + outs[4].sum()).backward()

    for _ in range(5):
        passes()
    t = time.perf_counter()
    for _ in range(args.updates):
        passes()
    return update_ms, (time.perf_counter() - t) / args.updates * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="Pendulum-v1")
    p.add_argument("--steps", type=int, default=300, help="timed env steps per run (each with one update)")
    p.add_argument("--windows", type=int, default=WINDOWS, help="LSTM windows per update (algo.batch_size)")
    p.add_argument("--length", type=int, default=LENGTH, help="steps per window (algo.sequence_length)")
    p.add_argument("--memory-hidden", type=int, default=128, help="LSTM width (algo.memory_hidden)")
    p.add_argument("--warmup", type=int, default=None,
                   help="random steps before the updates (default: a quarter of the batch in transitions)")
    p.add_argument("--pairs", type=int, default=1, help="MLP/LSTM pairs, alternating")
    p.add_argument("--updates", type=int, default=20, help="updates timed for the update-vs-floor line")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    if args.warmup is None:
        args.warmup = args.length * args.windows // 4
    torch.set_num_threads(args.threads)
    print(f"{args.env} with velocities masked; batch {args.windows * args.length} transitions (LSTM: {args.windows} "
          f"windows of {args.length}, {args.memory_hidden} wide); {args.steps} timed steps after {args.warmup}; "
          f"{args.threads} thread(s)")
    rates: dict[str, list[float]] = {"mlp": [], "lstm": []}
    for i in range(args.pairs):
        for name in (("mlp", "lstm") if i % 2 == 0 else ("lstm", "mlp")):
            rate = timed_run(args, name == "lstm")
            rates[name].append(rate)
            print(f"  {name:4s} {rate:7.1f} steps/s   ({load()})", flush=True)
    mlp, lstm = statistics.median(rates["mlp"]), statistics.median(rates["lstm"])
    print(f"whole loop: MLP SAC {mlp:.1f} steps/s, LSTM SAC {lstm:.1f} steps/s, ratio {lstm / mlp:.2f} "
          f"(goal >= 0.33)")
    update_ms, floor_ms = update_and_floor(args)
    print(f"LSTM SAC update {update_ms:.1f} ms; its LSTM passes alone (5 forward, 2 backward) {floor_ms:.1f} ms: "
          f"{update_ms / floor_ms:.2f}x the floor   ({load()})")


if __name__ == "__main__":
    main()
