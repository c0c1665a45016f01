"""Evaluation: the deterministic (mean) action over M episodes, with success rate where the task has one."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from softac.algos.common import obs_to_tensor
from softac.config import EnvConfig
from softac.envs import make_env


# Figures a task reports in ``info`` at an episode's end, averaged over the episodes that report them: the success
# rate (goal tasks), the crash rate (highway-env's collisions), CarRacing-v3's own score of the episode (the racing
# env, under the episode's endings; env.kwargs.rules=carracing gives CarRacing-v3's endings too).
EPISODE_END_INFO = {"is_success": "success_rate", "crashed": "crash_rate", "carracing_score": "carracing_score"}


def evaluate(actor, env_cfg: EnvConfig, episodes: int, seed: int, device="cpu", deterministic: bool = True) -> dict:
    """Run ``episodes`` episodes on fresh envs seeded ``seed, seed+1, ...``; returns summary figures.

    Returns are the task's own score: a reward reshaped for training (``refined_reward``) is not
    used here, so evaluations compare with published figures.
    """
    env = make_env(dataclasses.replace(env_cfg, refined_reward=False))
    returns, lengths = [], []
    at_end = {key: [] for key in EPISODE_END_INFO}
    device = torch.device(device)
    try:
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            total, n, done, info = 0.0, 0, False, {}
            while not done:
                batch = obs_to_tensor({k: np.asarray(v)[None] for k, v in obs.items()}, device)
                with torch.inference_mode():
                    action = actor.act(batch, deterministic)[0].cpu().numpy()
                obs, reward, terminated, truncated, info = env.step(action)
                total += float(reward)
                n += 1
                done = terminated or truncated
            returns.append(total)
            lengths.append(n)
            for key, values in at_end.items():
                if key in info:
                    values.append(float(info[key]))
    finally:
        env.close()
    r = np.asarray(returns)
    out = {"return_mean": float(r.mean()), "return_std": float(r.std()), "return_min": float(r.min()),
           "return_max": float(r.max()), "length_mean": float(np.mean(lengths)), "episodes": episodes,
           "returns": returns}
    out.update({EPISODE_END_INFO[key]: float(np.mean(values)) for key, values in at_end.items() if values})
    return out


def format_eval(res: dict) -> str:
    line = (f"return {res['return_mean']:.1f} ± {res['return_std']:.1f} (min {res['return_min']:.1f}, "
            f"max {res['return_max']:.1f}) over {res['episodes']} episodes, mean length {res['length_mean']:.0f}")
    if "success_rate" in res:
        line += f", success rate {100 * res['success_rate']:.0f}%"
    if "crash_rate" in res:
        line += f", crash rate {100 * res['crash_rate']:.0f}%"
    if "carracing_score" in res:
        line += f", CarRacing-v3 score {res['carracing_score']:.1f}"
    return line
