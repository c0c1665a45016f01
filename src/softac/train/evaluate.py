"""Evaluation: the deterministic (mean) action over M episodes, with the figures the task declares (success rate...)."""

from __future__ import annotations

import numpy as np
import torch

from softac.algos.common import obs_to_tensor
from softac.config import SELECTION_SEED, TEST_SEED, EnvConfig
from softac.envs import make_env
from softac.envs.spec import SUCCESS, EpisodeMetric, probe
from softac.envs.tasks import LEGACY_METRICS, metric_text, scored_env


def selection_seeds(run_seed: int, episodes: int) -> range:
    """The episode seeds of the evaluations during training, which pick ``best.pt``: 1,000,000 + run.seed + k. The
    config keeps them below 10,000,000 (``run.eval_episodes``), so they never meet the final test's."""
    return range(SELECTION_SEED + run_seed, SELECTION_SEED + run_seed + episodes)


def final_test_seeds(episodes: int, first: int = TEST_SEED) -> range:
    """The episode seeds of a final test (``softac eval``): ``first`` + k, from 10,000,000 unless told otherwise."""
    return range(first, first + episodes)


def evaluate(actor, env_cfg: EnvConfig, episodes: int, seed: int, device="cpu", deterministic: bool = True,
             factory=None, metrics: tuple[EpisodeMetric, ...] | None = None) -> dict:
    """Run ``episodes`` episodes on fresh envs seeded ``seed, seed+1, ...``; returns summary figures.

    Returns are the task's own score: a reward reshaped for training (``env.bipedal.refined_reward``) is not
    used here, so evaluations compare with published figures. ``factory``: the user's env (``train(env=...)``).
    The episode metrics the env declares (``episode_metrics``, :mod:`softac.envs.spec`), or ``metrics``, are
    averaged over the episodes whose last step reports them, each under its name; ``metrics`` in the result
    says which were declared.
    """
    scored = scored_env(env_cfg)
    env = make_env(scored, factory=factory)
    returns, lengths, succeeded = [], [], []  # succeeded: the returns of the episodes that report success
    ends = []  # per episode, the declared metrics its last step reported (a test's per-episode record)
    metrics = probe(env, env_cfg.id).metrics if metrics is None else tuple(metrics)
    at_end = [(m, []) for m in metrics]
    device = torch.device(device)
    recurrent = getattr(actor, "recurrent", False)  # a recurrent actor carries its memory between steps
    try:
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            if recurrent:
                actor.reset_memory()
            total, n, done, info = 0.0, 0, False, {}
            while not done:
                batch = obs_to_tensor({k: np.asarray(v)[None] for k, v in obs.items()}, device)
                with torch.inference_mode():
                    action = actor.act(batch, deterministic)[0].cpu().numpy()
                if not np.isfinite(action).all():  # the env would step on and report `return nan`
                    from softac.nonfinite import nonfinite_action

                    raise nonfinite_action(actor, f"evaluation episode {ep} (seed {seed + ep}), step {n}")
                obs, reward, terminated, truncated, info = env.step(action)
                if recurrent:
                    actor.observe_reward([float(reward)])
                total += float(reward)
                n += 1
                done = terminated or truncated
            returns.append(total)
            lengths.append(n)
            for m, values in at_end:
                if m.info_key in info:
                    values.append(float(info[m.info_key]))
            ends.append({m.name: float(info[m.info_key]) for m, _ in at_end if m.info_key in info})
            if SUCCESS in metrics and info.get(SUCCESS.info_key):
                succeeded.append(total)
    finally:
        if recurrent:
            actor.reset_memory()  # whoever acts with this actor next starts from an episode's start
        env.close()
    r = np.asarray(returns)
    out = {"return_mean": float(r.mean()), "return_std": float(r.std()), "return_min": float(r.min()),
           "return_max": float(r.max()), "length_mean": float(np.mean(lengths)), "episodes": episodes,
           "returns": returns, "lengths": lengths, "episode_metrics": ends}
    out.update({m.name: float(np.mean(values)) for m, values in at_end if values})
    if succeeded:  # report 003's other test figure: the mean return of the successful episodes
        out["success_return_mean"] = float(np.mean(succeeded))
    out["metrics"] = metrics
    return out


def format_eval(res: dict) -> str:
    """One line: the return, then each declared metric the episodes reported (rates as percentages)."""
    line = (f"return {res['return_mean']:.1f} ± {res['return_std']:.1f} (min {res['return_min']:.1f}, "
            f"max {res['return_max']:.1f}) over {res['episodes']} episodes, mean length {res['length_mean']:.0f}")
    for m in res.get("metrics", LEGACY_METRICS):
        if m.name in res:
            line += f", {metric_text(m)} " + (f"{100 * res[m.name]:.0f}%" if m.percent else f"{res[m.name]:.1f}")
    if "success_return_mean" in res:
        line += f", mean return of the successful episodes {res['success_return_mean']:.1f}"
    return line
