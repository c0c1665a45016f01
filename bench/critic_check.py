"""A pixel run's critic and encoder, read from its checkpoint's replay (docs/notes/benchmarks-log-2026-12.md, "The restart with stalls
terminated"; "Both asymmetric agents collapsed").

    .venv/bin/python bench/critic_check.py runs/report000-racing/asymmetric/seed0 [more runs] [--n 2048]

For each run (its checkpoint must hold the replay: ``buffer.save_with_checkpoint``): the replayed rewards' range,
the critics' Q on replayed (s, a) and its |TD error| against the run's own target
r + gamma (1 - d)(agg Q_targ(s', a') - alpha log pi(a'|s')), as quantiles; and a linear probe: how well the critic's
CNN features of the frames predict each privileged car-state feature (ridge regression, R^2 on a held-out half);
what Q reads (its change when the frames, or the car state, of the batch are shuffled across its rows);
and each convolution's dead filters: channels whose ReLU is off at every position of every checked frame stack, for
the trained CNN and for a freshly initialised one of the same config (seed 0) on the same frames.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from softac.algos.sac import _frames_as_float
from softac.buffers.frames import FrameReplayBuffer
from softac.envs import make_env
from softac.envs.racing import STATE_NAMES
from softac.losses.sac import aggregate, soft_target
from softac.nets import make_encoder
from softac.policy import load_learner


def check(run: str, n: int, chunk: int = 256) -> None:
    cfg, algo, state = load_learner(run)
    if state.get("buffer") is None:
        raise SystemExit(f"error: {run}: its checkpoint holds no replay (buffer.save_with_checkpoint: false)")
    env = make_env(cfg.env)
    space = env.observation_space
    env.close()
    action_dim = int(np.prod(env.action_space.shape))
    buf = FrameReplayBuffer(cfg.buffer.capacity, space, action_dim, cfg.algo.gamma, chunk, frame_keys=("image",))
    buf.load_state_dict(state["buffer"])
    n = min(n, len(buf))
    idx = buf.index(torch.as_tensor(np.random.default_rng(0).choice(len(buf), n, replace=False)))
    rewards = buf.reward[buf.index(torch.arange(len(buf)))]
    q, td, feats, targets = [], [], [], []
    # What Q reads: the critics' Q with one leaf's rows shuffled across the batch (the image of another moment, or
    # its car state), the action and the other leaf kept; a leaf Q ignores leaves Q unchanged.
    moved = {k: [] for k in ("image", "state") if k in space.spaces}
    gen = torch.Generator().manual_seed(0)
    cnn = algo.critic.encoder.leaf["image"]
    torch.manual_seed(0)
    fresh = make_encoder(space, cfg.algo.critic_keys, cfg.algo).leaf["image"]  # the run's CNN, as initialised
    alive = {"trained": None, "initialised": None}
    alpha = algo.log_alpha.exp()
    with torch.no_grad():
        for i in range(0, n, chunk):
            b = _frames_as_float(buf.gather(idx[i:i + chunk]), algo._frame_dtype)
            a2, lp2 = algo.actor.sample(b.next_obs)
            y = soft_target(cfg.algo.reward_scale * b.reward, b.discount,
                            aggregate(algo.critic_target(b.next_obs, a2), cfg.algo.aggregation), lp2, alpha)
            qi = algo.critic(b.obs, b.action)
            perm = torch.randperm(len(b.action), generator=gen)
            for k in moved:
                shuffled = {**b.obs, k: b.obs[k][perm]}
                moved[k].append((algo.critic(shuffled, b.action) - qi).abs().flatten())
            q.append(qi.flatten())
            td.append((qi - y).abs().flatten())
            feats.append(cnn(b.obs["image"]).double())
            targets.append(b.obs["state"].double())
            for name, net in (("trained", cnn), ("initialised", fresh)):
                on = [(m > 0).any(0).any(-1).any(-1) for m in net.feature_maps(b.obs["image"])]
                alive[name] = on if alive[name] is None else [a | o for a, o in zip(alive[name], on)]
    q, td = torch.cat(q).float().numpy(), torch.cat(td).float().numpy()
    print(f"{run}: step {state['step']}, {len(buf)} transitions replayed, {n} checked")
    print(f"  reward min / mean / max: {rewards.min():.2f} / {rewards.mean():.3f} / {rewards.max():.2f}")
    print("  Q quantiles 0.1 / 50 / 99.9 %: " + " / ".join(f"{v:.1f}" for v in np.quantile(q, [0.001, 0.5, 0.999]))
          + f", max {q.max():.1f}")
    print("  |TD error| quantiles 50 / 90 / 99 %: " + " / ".join(f"{v:.2f}" for v in np.quantile(td, [0.5, 0.9, 0.99])))
    if moved:
        print("  what Q reads: mean |Q change| with a leaf shuffled across the batch, against Q's std "
              f"{q.std():.2f}: " + ", ".join(f"{k} {torch.cat(v).float().mean():.2f}" for k, v in moved.items()))
    f, y = torch.cat(feats).numpy(), torch.cat(targets).numpy()
    x = np.c_[f, np.ones(len(f))]
    half = len(x) // 2
    w = np.linalg.solve(x[:half].T @ x[:half] + 1e-3 * np.eye(x.shape[1]), x[:half].T @ y[:half])
    err = ((x[half:] @ w - y[half:]) ** 2).sum(0)
    r2 = 1 - err / ((y[half:] - y[half:].mean(0)) ** 2).sum(0)
    print("  linear probe R^2 (CNN features -> car state): " + ", ".join(f"{k} {v:.2f}" for k, v in zip(STATE_NAMES, r2)))
    for name, on in alive.items():
        print(f"  dead filters, {name}: " + ", ".join(f"conv{i + 1} {int((~a).sum())}/{len(a)}" for i, a in enumerate(on))
              + (" (frames centred)" if cnn.centred else ""))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--n", type=int, default=2048, help="replayed transitions checked per run")
    args = p.parse_args()
    torch.set_num_threads(1)
    for run in args.runs:
        check(run, args.n)


if __name__ == "__main__":
    main()
