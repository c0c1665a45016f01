"""Speed: the bipedal-walker-hardcore preset's whole training loop against sb3-contrib's TQC at equal settings.

    .venv/bin/pip install -e '.[bench]'                  # stable-baselines3 + sb3-contrib, benchmark-only extras
    .venv/bin/python bench/hardcore_speed.py             # 2 pairs, 5k timed steps after a 2k warm-up, 1 thread
    .venv/bin/python bench/hardcore_speed.py --checkpoint-size   # the preset's checkpoint with and without replay

Both train on BipedalWalkerHardcore-v3 with the preset's settings less its CrossQ (sb3-contrib's CrossQ has no
quantile critics, so both sides run TQC: 2 critics x 25 quantiles, 2 dropped per critic; 400x300 nets, batch 256, gamma 0.99, tau 0.01, learned alpha, lr 7.3e-4 decayed linearly over the run,
one gradient step per env step, buffer 1e6); only learning_starts and the run's length are the bench's. Runs
alternate (sb3-contrib, softac, softac, sb3-contrib, ...), each in a fresh process, and the ratio is of the medians.
softac runs its real loop (``softac.train.train``) with the preset's config, so any setting that leaves the fast path
(``algo.critic_layer_norm``: autograd critics) shows here: ``--set algo.critic_layer_norm=true``. Only steps after
the warm-up (random actions, no updates) are timed, and for softac not its first 200 steps with updates either (the
one-off compile of the update, printed on its own line). The load average is printed with every run: on a shared
machine read the ratio, not the absolute rates.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

SETTLE = 200  # softac's first steps with updates, not timed: they hold the compile of the update


def load() -> str:
    return "load %.1f/%.1f/%.1f" % os.getloadavg()


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, StopIteration):
        return platform.processor() or "unknown CPU"


def preset_config(args, run_dir: Path | None = None):
    from softac.config import load_config

    over = [f"algo.learning_starts={args.warmup}", f"run.total_steps={args.warmup + args.steps}",
            f"run.threads={args.threads}", "run.eval_every=1000000000", "run.eval_episodes=1",
            "run.checkpoint_every=1000000000", f"run.log_every={SETTLE}", "run.progress=false",
            f"run.seed={args.seed}", f"algo.compile={args.compile}",
            # TQC on both sides: sb3-contrib has no CrossQ with quantile critics, so the preset's CrossQ is off here
            "algo.crossq=false", "algo.policy_delay=1", "algo.adam_beta1=0.9", *args.set]
    if run_dir is not None:
        over += [f"run.out_dir={run_dir.parent}", f"run.name={run_dir.name}"]
    return load_config(args.preset, over)


def run_softac(args) -> float:
    from softac.log import read_csv
    from softac.train import train

    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        train(preset_config(args, run_dir), force=True, run_dir=run_dir)
        at = {int(r["step"]): r["time"] for r in read_csv(run_dir / "train.csv")}
    start, end = args.warmup + SETTLE, args.warmup + args.steps
    print(f"         softac's first {SETTLE} steps with updates: {at[start] - at[args.warmup]:.1f} s "
          f"(compile={args.compile})", flush=True)
    return (end - start) / (at[end] - at[start])


def run_sb3(args) -> float:
    """sb3-contrib's TQC with the preset's settings, read from the same config."""
    import gymnasium as gym
    from sb3_contrib import TQC

    cfg = preset_config(args)
    a = cfg.algo
    lr = a.lr_critic
    # RL Zoo's lin_7.3e-4: progress_remaining goes 1 -> 0 over the run, as softac's lr_schedule=linear does (the
    # second learn call below counts it over warm-up + timed steps, softac's run.total_steps).
    schedule = (lambda progress: progress * lr) if getattr(a, "lr_schedule", "constant") == "linear" else lr
    env = gym.make(cfg.env.id)
    model = TQC("MlpPolicy", env, learning_rate=schedule, buffer_size=cfg.buffer.capacity, learning_starts=args.warmup,
                batch_size=a.batch_size, tau=a.tau, gamma=a.gamma, train_freq=a.update_every,
                gradient_steps=a.gradient_steps, ent_coef="auto", top_quantiles_to_drop_per_net=a.top_quantiles_to_drop,
                policy_kwargs=dict(net_arch=list(a.hidden_sizes), n_quantiles=a.n_quantiles, n_critics=a.n_critics),
                device="cpu", seed=args.seed, verbose=0)
    model.learn(args.warmup)
    t = time.perf_counter()
    model.learn(args.steps, reset_num_timesteps=False)
    rate = args.steps / (time.perf_counter() - t)
    env.close()
    return rate


def run_side(args, who: str) -> float:
    argv = [sys.executable, __file__, "--one", who, "--steps", str(args.steps), "--warmup", str(args.warmup),
            "--threads", str(args.threads), "--seed", str(args.seed), "--preset", args.preset,
            "--compile", args.compile, *[x for s in args.set for x in ("--set", s)]]
    out = subprocess.run(argv, capture_output=True, text=True, check=True).stdout.strip().splitlines()
    for line in out[:-1]:
        print(line, flush=True)
    return float(out[-1])


def checkpoint_sizes(args) -> None:
    """The preset's checkpoint at a full replay (capacity transitions) and without the replay, in bytes on disk."""
    from softac.config import replace
    from softac.train.checkpoint import save_checkpoint
    from softac.train.loop import Trainer

    cfg = preset_config(args)
    with tempfile.TemporaryDirectory() as tmp:
        for with_replay in (False, True):
            c = replace(cfg, **{"buffer.save_with_checkpoint": with_replay})
            trainer = Trainer(c, Path(tmp))
            try:
                buf = trainer.buffer
                buf.size = buf.capacity  # a full replay: what a checkpoint after 1M steps holds
                state = trainer.state_dict()
                path = Path(tmp) / f"checkpoint-{with_replay}.pt"
                save_checkpoint(state, path)
                size = path.stat().st_size
            finally:
                trainer.close()
            what = f"with the replay ({buf.capacity:,} transitions)" if with_replay else "without the replay"
            print(f"{args.preset} checkpoint {what}: {size / 1e6:.1f} MB ({size / 2 ** 30:.3f} GiB)", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=5000, help="timed env steps per run (after the warm-up)")
    p.add_argument("--warmup", type=int, default=2000, help="random-action steps before updates start")
    p.add_argument("--pairs", type=int, default=2, help="sb3-contrib/softac pairs, alternating")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads for both")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preset", default="bipedal-walker-hardcore")
    p.add_argument("--set", action="append", default=[], help="a softac override, key=value (repeatable)")
    p.add_argument("--compile", default="on", choices=["auto", "on", "off"],
                   help="softac's algo.compile (on: what a 2M-step run gets; the bench's runs are short)")
    p.add_argument("--no-sb3", action="store_true", help="softac only (no ratio)")
    p.add_argument("--checkpoint-size", action="store_true", help="only the checkpoint sizes")
    p.add_argument("--one", choices=["sb3", "softac"], help=argparse.SUPPRESS)  # internal: one run here
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.one:
        print(run_sb3(args) if args.one == "sb3" else run_softac(args))
        return 0
    if args.checkpoint_size:
        checkpoint_sizes(args)
        return 0
    print(f"{cpu_model()}, torch {torch.__version__}, {args.threads} thread(s), preset {args.preset} "
          f"{' '.join(args.set)}, {args.steps} timed steps after a {args.warmup}-step warm-up; {load()}", flush=True)
    sides = ["softac"] if args.no_sb3 else ["sb3", "softac"]
    rates: dict[str, list[float]] = {who: [] for who in sides}
    for i in range(args.pairs):
        for who in sides if i % 2 == 0 else sides[::-1]:
            before = load()
            rate = run_side(args, who)
            rates[who].append(rate)
            print(f"pair {i + 1}  {who:7s} {rate:7.1f} env steps/s   ({before} -> {load()})", flush=True)
    med = {who: statistics.median(v) for who, v in rates.items()}
    print(f"softac {args.preset}: median {med['softac']:.1f} env steps/s over {len(rates['softac'])} runs")
    if "sb3" in med:
        print(f"sb3-contrib TQC:  median {med['sb3']:.1f} env steps/s over {len(rates['sb3'])} runs")
        print(f"ratio softac / sb3-contrib: {med['softac'] / med['sb3']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
