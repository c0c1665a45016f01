"""Speed: softac SAC against Stable-Baselines3 SAC at equal settings, side by side on this machine.

    .venv/bin/pip install -e '.[bench]'          # Stable-Baselines3 is a benchmark-only extra
    .venv/bin/python bench/speed.py              # 3 pairs, 10k timed steps after a 1k warm-up, 2 threads

Both learners train on BipedalWalker-v3 with the same hyper-parameters (256x256 nets, batch 256,
gamma 0.99, tau 0.005, learned alpha, lr 3e-4, one gradient step per env step, buffer 1e6) for the
same number of steps; the runs alternate (SB3, softac, softac, SB3, ...), each in a fresh process (a learner
run earlier in the same process slows the next: softac ran 13 % slower after SB3 runs in its process; with
``--same-process`` they share one), so that machine noise hits both alike, and the ratio is of the medians. softac runs its real training
loop (``softac.train.train`` with a ``Config``), SB3 its ``learn``. Only the steps after the
warm-up (random actions, no updates) are timed, and for softac not its first 200 steps with updates either:
they hold the one-off compile of the update (``algo.compile``), printed on its own line.

``--gate`` is the gate of each update written once: instead of SB3 it alternates softac with the single-source
step (``softac.algos.sac_step``: autograd over ``softac.losses``, compiled whole) and softac with the hand-written
gradients (``softac.fast.sac``) it would replace, for ``--algo tqc``, in fresh processes, and prints the ratio
(SAC's expected critics, TD3 and PPO have passed their gates: their single-source steps are their only updates).
bench/gate_inprocess.py alternates the two inside one run instead, which this machine's process-to-process noise
needs. ``--one
single-source --algo ppo`` still times PPO's whole loop on its preset's task (``inverted-pendulum-ppo``: 1024-step
rollouts; its first rollout and update, which hold the compile, are its warm-up, and ``--steps`` is rounded up to
whole rollouts).

It then times softac's update alone (``SAC.update`` on replayed batches) against the floor: the
same networks' forward + backward + Adam steps of one update with the SAC arithmetic (sampling,
log-probs, losses, temperature, Polyak) left out. The load average is printed with every run: on
a shared machine identical runs differ by up to 2x, so read the ratio, not the absolute rates.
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

import numpy as np
import torch

from softac.algos.common import frozen, gradient_step
from softac.algos.sac import SACLearner
from softac.buffers import ReplayBuffer
from softac import fast
from softac.config import BufferConfig, Config, EnvConfig, RunConfig, SACConfig, TD3Config, load_config
from softac.log import RunLogger, read_csv
from softac.train import train

# softac's first SETTLE steps with updates are not timed: with algo.compile they hold the one-off compile of the
# update (what a long run pays once; ``auto`` compiles every run of >= 10k updates), printed on its own.
SETTLE = 200
# PPO's bench task: the preset of its learning test (tests/test_ppo.py), InvertedPendulum-v5.
PPO_PRESET = "inverted-pendulum-ppo"
HYPER = dict(gamma=0.99, tau=0.005, lr=3e-4, batch_size=256, hidden=(256, 256), buffer=1_000_000)


def load() -> str:
    return "load %.1f/%.1f/%.1f" % os.getloadavg()


def algo_config(args, precision: str):
    """softac's learner for ``--algo``: SAC, TQC (SAC with 25 quantiles a critic, 2 dropped) or TD3, at HYPER."""
    h = HYPER
    shared = dict(gamma=h["gamma"], tau=h["tau"], lr_actor=h["lr"], lr_critic=h["lr"], batch_size=h["batch_size"],
                  hidden_sizes=h["hidden"], learning_starts=args.warmup, precision=precision, compile=args.compile)
    if args.algo == "td3":
        return TD3Config(**shared)
    tqc = dict(critic="quantile", n_quantiles=25, top_quantiles_to_drop=2) if args.algo == "tqc" else {}
    return SACConfig(lr_alpha=h["lr"], learn_alpha=True, alpha=1.0, **tqc, **shared)


def ppo_rollout() -> int:
    """PPO's rollout length on its bench task (one env): its warm-up, and the unit its timed steps come in."""
    return load_config(PPO_PRESET).algo.n_steps


def timed_window(args) -> tuple[int, int, int]:
    """(steps before the timed ones, the first timed step, the last): for PPO its first rollout and update, then
    whole rollouts; else the warm-up and SETTLE more steps, then the rest of ``--steps``."""
    if args.algo == "ppo":
        n = ppo_rollout()
        return n, n, n * (1 + -(-args.steps // n))
    return args.warmup, args.warmup + SETTLE, args.warmup + args.steps


def ppo_config(args, precision: str, run_dir: Path) -> Config:
    """PPO on its preset's task, a train row at the end of every rollout (after its update)."""
    n, _, end = timed_window(args)
    return load_config(PPO_PRESET, [
        f"env.id={args.env}", f"algo.precision={precision}", f"algo.compile={args.compile}", f"run.total_steps={end}",
        f"run.seed={args.seed}", "run.eval_every=1000000000", "run.eval_episodes=1",
        "run.checkpoint_every=1000000000", f"run.log_every={n}", f"run.out_dir={run_dir.parent}",
        f"run.name={run_dir.name}", f"run.threads={args.threads}", "run.progress=false",
        "description=bench/speed.py"])


def softac_config(args, precision: str, run_dir: Path, beside: bool = False) -> Config:
    if args.algo == "ppo":
        return ppo_config(args, precision, run_dir)
    h = HYPER
    return Config(
        env=EnvConfig(id=args.env, step_beside_update=beside),
        algo=algo_config(args, precision),
        buffer=BufferConfig(capacity=h["buffer"]),
        run=RunConfig(total_steps=args.warmup + args.steps, seed=args.seed, eval_every=10 ** 9, eval_episodes=1,
                      checkpoint_every=10 ** 9, log_every=SETTLE, out_dir=str(run_dir.parent),
                      name=run_dir.name, threads=args.threads, progress=False),
        description="bench/speed.py")


def run_softac(args, precision: str, beside: bool = False) -> tuple[float, float]:
    """(env steps per wall second, env steps per CPU second of this process), both over the steps after
    the warm-up: the loop's train.csv has the wall clock at each logged step, and the process's CPU clock
    is read whenever the loop writes a train row (a wrapper around ``RunLogger.log``, this process only)."""
    cpu_at: dict[int, float] = {}
    write = RunLogger.log

    def log_with_cpu_clock(self, kind, step, values):
        if kind == "train":
            cpu_at[int(step)] = time.process_time()
        return write(self, kind, step, values)

    RunLogger.log = log_with_cpu_clock
    try:
        with tempfile.TemporaryDirectory() as tmp:
            run_dir = Path(tmp) / "run"
            train(softac_config(args, precision, run_dir, beside), force=True, run_dir=run_dir)
            rows = read_csv(run_dir / "train.csv")
    finally:
        RunLogger.log = write
    at = {int(r["step"]): r["time"] for r in rows}
    warmup, start, end = timed_window(args)
    if args.algo == "ppo":
        print(f"         softac's first rollout and its update: {at[start]:.1f} s (compile={args.compile})", flush=True)
    else:
        print(f"         softac's first {SETTLE} steps with updates: {at[start] - at[warmup]:.1f} s "
              f"(compile={args.compile})", flush=True)
    return (end - start) / (at[end] - at[start]), (end - start) / (cpu_at[end] - cpu_at[start])


def run_sb3(args) -> tuple[float, float]:
    import gymnasium as gym
    from stable_baselines3 import SAC as SB3SAC

    h = HYPER
    env = gym.make(args.env)
    model = SB3SAC("MlpPolicy", env, learning_rate=h["lr"], buffer_size=h["buffer"], learning_starts=args.warmup,
                   batch_size=h["batch_size"], tau=h["tau"], gamma=h["gamma"], train_freq=1, gradient_steps=1,
                   ent_coef="auto", policy_kwargs=dict(net_arch=list(h["hidden"])), device="cpu", seed=args.seed,
                   verbose=0)
    model.learn(args.warmup)
    t, cpu = time.perf_counter(), time.process_time()
    model.learn(args.steps, reset_num_timesteps=False)
    rate, cpu_rate = args.steps / (time.perf_counter() - t), args.steps / (time.process_time() - cpu)
    env.close()
    return rate, cpu_rate


def _filled_buffer(algo_cfg: SACConfig, n: int = 5000, obs_dim: int = 24, action_dim: int = 4):
    import gymnasium as gym

    space = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)})
    buf = ReplayBuffer(n, space, action_dim, algo_cfg.gamma, algo_cfg.batch_size, seed=0)
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((n, obs_dim)).astype(np.float32)
    buf.add({"obs": obs}, rng.uniform(-1, 1, (n, action_dim)), rng.standard_normal(n), {"obs": np.roll(obs, -1, 0)},
            np.zeros(n))
    return space, buf


def floor_step(algo: SACLearner, batch) -> None:
    """The networks' work in one SAC update, nothing else: the target's actor and critic forwards, the
    critic's forward + backward + Adam, the actor's forward + backward through the frozen critics + Adam."""
    with torch.no_grad():
        next_mean, _ = algo.actor(batch.next_obs)
        algo.critic_target(batch.next_obs, next_mean)
    gradient_step(algo.critic_opt, algo.critic(batch.obs, batch.action).sum())
    mean, _ = algo.actor(batch.obs)
    with frozen(algo.critic):
        q = algo.critic(batch.obs, mean)
    gradient_step(algo.actor_opt, q.sum())


def time_updates(args, precision: str, repeats: int = 7, n: int = 50) -> tuple[float, float]:
    """(updates/s of SAC.update, updates/s of the floor), medians of interleaved blocks."""
    cfg = SACConfig(lr_actor=1e-5, lr_critic=1e-5, precision=precision, compile=args.compile)
    space, buf = _filled_buffer(cfg)
    algo = SACLearner(cfg, space, 4)
    algo.compile_update(10 ** 9)  # as a long run would
    upd, flo = [], []
    for _ in range(5):
        algo.update(buf.sample())
        floor_step(algo, buf.sample())
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            algo.update(buf.sample())
        upd.append(n / (time.perf_counter() - t))
        t = time.perf_counter()
        for _ in range(n):
            floor_step(algo, buf.sample())
        flo.append(n / (time.perf_counter() - t))
    return statistics.median(upd), statistics.median(flo)


def run_side(args, who: str) -> tuple[float, float]:
    """(wall, CPU) rates of one run of ``who`` (sb3, softac, beside, or the gate's single-source / hand-written):
    in a fresh process unless --same-process."""
    if args.same_process or args.one:
        if who == "sb3":
            return run_sb3(args)
        if who in ("single-source", "hand-written"):  # the gate's sides; every other side runs softac's default
            fast.HAND_WRITTEN.discard("tqc")  # TQC's variant of SAC (softac.learners.variant): its hand-written update
            if who == "hand-written":
                fast.HAND_WRITTEN.add("tqc")
        return run_softac(args, args.precision, who == "beside")
    argv = [sys.executable, __file__, "--one", who, "--steps", str(args.steps), "--warmup", str(args.warmup),
            "--threads", str(args.threads), "--env", args.env, "--seed", str(args.seed), "--precision", args.precision,
            "--compile", args.compile, "--algo", args.algo]
    out = subprocess.run(argv, capture_output=True, text=True, check=True).stdout.strip().splitlines()
    for line in out[:-1]:
        print(line, flush=True)
    wall, cpu = out[-1].split()
    return float(wall), float(cpu)


def gate(args) -> int:
    """The single-source step against the hand-written update, whole-loop steps/s, alternating fresh processes."""
    sides = ["single-source", "hand-written"]
    rates: dict[str, list[tuple[float, float]]] = {who: [] for who in sides}
    for i in range(args.pairs):
        for who in sides if i % 2 == 0 else sides[::-1]:
            before = load()
            wall, cpu = run_side(args, who)
            rates[who].append((wall, cpu))
            print(f"pair {i + 1}  {who:13s} {wall:7.1f} env steps/s wall, {cpu:7.1f} per CPU-second   "
                  f"({before} -> {load()})", flush=True)
    med = {who: (statistics.median(r[0] for r in v), statistics.median(r[1] for r in v)) for who, v in rates.items()}
    for who in sides:
        print(f"{args.algo} {who:13s}: median {med[who][0]:.1f} env steps/s wall, {med[who][1]:.1f} per CPU-second")
    print(f"gate {args.algo} {args.threads} threads: single-source / hand-written = "
          f"{med[sides[0]][0] / med[sides[1]][0]:.3f} wall, {med[sides[0]][1] / med[sides[1]][1]:.3f} CPU time")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=10_000, help="timed env steps per run (after the warm-up)")
    p.add_argument("--warmup", type=int, default=1000,
                   help="random-action steps before updates start (PPO: its first rollout instead)")
    p.add_argument("--pairs", type=int, default=3, help="SB3/softac pairs, alternating")
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads for both")
    p.add_argument("--env", default=None, help="BipedalWalker-v3; PPO: its preset's, InvertedPendulum-v5")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--precision", default=SACConfig().precision, help="softac's SACConfig.precision")
    p.add_argument("--no-sb3", action="store_true", help="softac only (no ratio)")
    p.add_argument("--updates-only", action="store_true", help="only the update-vs-floor timing")
    p.add_argument("--no-floor", action="store_true", help="skip the update-vs-floor timing")
    p.add_argument("--beside", action="store_true",
                   help="also time softac with env.step_beside_update (the env steps in its own process during the update)")
    p.add_argument("--compile", default="on", choices=["auto", "on", "off"],
                   help="softac's SACConfig.compile (on: what a long run gets; the bench's runs are short)")
    p.add_argument("--same-process", action="store_true", help="run every side in this process (the old way)")
    p.add_argument("--algo", default="sac", choices=["sac", "tqc", "td3", "ppo"],
                   help="softac's learner (SB3's is SAC; ppo: --one single-source only)")
    p.add_argument("--gate", action="store_true",
                   help="alternate softac's single-source step and its hand-written update instead of SB3")
    p.add_argument("--one", choices=["sb3", "softac", "beside", "single-source", "hand-written"],
                   help=argparse.SUPPRESS)  # internal: one run here
    args = p.parse_args(argv)
    if (args.gate or args.one == "hand-written") and args.algo != "tqc":
        raise SystemExit(f"error: --gate --algo {args.algo}: its single-source step (softac.algos.{args.algo}_step) "
                         "is its only update now, so there is nothing to gate it against; TQC's (--algo tqc) is left")
    if args.algo == "ppo" and not args.one:
        p.error("--algo ppo is timed by --one single-source alone (SB3's side and the update-alone floor are SAC's)")
    if args.env is None:
        args.env = load_config(PPO_PRESET).env.id if args.algo == "ppo" else "BipedalWalker-v3"
    torch.set_num_threads(args.threads)
    if args.one:
        print(*run_side(args, args.one))
        return 0
    warmup, start, end = timed_window(args)
    timed = f"{end - start} steps after its first {warmup}-step rollout" if args.algo == "ppo" else \
        f"{args.steps} steps after a {args.warmup}-step warm-up"
    print(f"torch {torch.__version__}, {args.threads} threads, {args.env}, {timed}, softac {args.algo} "
          f"precision={args.precision} compile={args.compile}; {load()}", flush=True)
    if args.gate:
        return gate(args)

    if not args.updates_only:
        # Wall-clock rate is what a user sees; the CPU-time rate (steps per CPU second of this process)
        # is far less sensitive to other processes on a shared machine.
        sides = ["sb3", "softac"] + (["beside"] if args.beside else [])
        rates: dict[str, list[tuple[float, float]]] = {who: [] for who in sides}
        for i in range(args.pairs):
            order = sides if i % 2 == 0 else sides[::-1]
            for who in order:
                if who == "sb3" and args.no_sb3:
                    continue
                before = load()
                wall, cpu = run_side(args, who)
                rates[who].append((wall, cpu))
                print(f"pair {i + 1}  {who:7s} {wall:7.1f} env steps/s wall, {cpu:7.1f} per CPU-second   "
                      f"({before} -> {load()})", flush=True)
        med = {who: (statistics.median(r[0] for r in v), statistics.median(r[1] for r in v))
               for who, v in rates.items() if v}
        print(f"softac SAC ({args.precision}): median {med['softac'][0]:.1f} env steps/s wall, "
              f"{med['softac'][1]:.1f} per CPU-second, over {len(rates['softac'])} runs")
        if "beside" in med:
            print(f"softac SAC ({args.precision}, env.step_beside_update): median {med['beside'][0]:.1f} env steps/s "
                  f"wall, {med['beside'][1]:.1f} per CPU-second (the env process's CPU not counted)")
        if "sb3" in med:
            print(f"Stable-Baselines3 SAC:  median {med['sb3'][0]:.1f} env steps/s wall, "
                  f"{med['sb3'][1]:.1f} per CPU-second, over {len(rates['sb3'])} runs")
            print(f"ratio softac / SB3: {med['softac'][0] / med['sb3'][0]:.2f}x wall, "
                  f"{med['softac'][1] / med['sb3'][1]:.2f}x CPU time")
            if "beside" in med:
                print(f"ratio softac (env beside the update) / SB3: {med['beside'][0] / med['sb3'][0]:.2f}x wall")

    for precision in [] if args.no_floor else dict.fromkeys([args.precision, "fp32"]):
        u, f = time_updates(args, precision)
        print(f"update alone ({precision}): {u:.0f} updates/s ({1e3 / u:.2f} ms); floor (same networks' fwd+bwd+Adam): "
              f"{f:.0f}/s ({1e3 / f:.2f} ms); update at {100 * u / f:.0f}% of the floor rate   ({load()})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
