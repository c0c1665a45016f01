"""PPO's equations as pure functions of tensors (Schulman et al. 2017, arXiv:1707.06347; GAE: arXiv:1506.02438).

Shapes: ``T`` rollout steps, ``n`` envs, ``B`` minibatch, ``A`` action dims.
"""

from __future__ import annotations

import math

import numpy as np

import torch


def generalized_advantage_estimate(reward: torch.Tensor, value: torch.Tensor, next_value: torch.Tensor,
                                   terminated: torch.Tensor, done: torch.Tensor, gamma: float,
                                   lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE(gamma, lambda) over a rollout; returns ``(advantage, returns)``, each ``[T, n]``.

    delta_t = r_t + gamma (1 - term_t) V(s_{t+1}) - V(s_t)
    A_t     = delta_t + gamma lambda (1 - done_t) A_{t+1}            (GAE paper eq. 16, PPO eq. 11)
    returns = A_t + V(s_t)  (the value target)

    ``next_value[t]`` is V of the true next state, also where the episode was truncated (a time limit
    bootstraps; only a termination stops the bootstrap); ``done`` (terminated or truncated) stops the
    sum of later deltas from leaking into the next episode.
    """
    not_term, not_done = 1.0 - terminated.float(), 1.0 - done.float()
    delta = reward + gamma * not_term * next_value - value
    advantage = torch.zeros_like(reward)
    running = torch.zeros_like(reward[0])
    for t in range(reward.shape[0] - 1, -1, -1):
        running = delta[t] + gamma * lam * not_done[t] * running
        advantage[t] = running
    return advantage, advantage + value


def normalize_advantage(advantage: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """(A - mean A) / (std A + eps) within the minibatch."""
    return (advantage - advantage.mean()) / (advantage.std() + eps) if advantage.numel() > 1 else advantage


def clipped_surrogate_loss(log_prob: torch.Tensor, old_log_prob: torch.Tensor, advantage: torch.Tensor,
                           clip_range: float) -> torch.Tensor:
    """-L^CLIP = -E[ min(r_t A_t, clip(r_t, 1 - eps, 1 + eps) A_t) ],  r_t = pi(a|s) / pi_old(a|s)   (eq. 7)."""
    ratio = torch.exp(log_prob - old_log_prob)
    unclipped = ratio * advantage
    clipped = ratio.clamp(1.0 - clip_range, 1.0 + clip_range) * advantage
    return -torch.min(unclipped, clipped).mean()


def ratio_diagnostics(log_ratio: torch.Tensor, clip_range: float) -> dict[str, torch.Tensor]:
    """How far the policy moved: KL(pi_old || pi) by the k3 estimator E[(r - 1) - log r], and the fraction of
    rows whose ratio r left [1 - eps, 1 + eps]."""
    ratio = log_ratio.exp()
    return {"approx_kl": ((ratio - 1) - log_ratio).mean(), "clip_fraction": ((ratio - 1).abs() > clip_range).float().mean()}


def value_loss(value: torch.Tensor, returns: torch.Tensor, old_value: torch.Tensor | None = None,
               clip_range_vf: float | None = None) -> torch.Tensor:
    """L^VF = 1/2 E[(V(s) - R)^2]; with clipping 1/2 E[max((V - R)^2, (V_old + clip(V - V_old, -c, c) - R)^2)]."""
    err = (value - returns).pow(2)
    if clip_range_vf is not None and old_value is not None:
        clipped = old_value + (value - old_value).clamp(-clip_range_vf, clip_range_vf)
        err = torch.max(err, (clipped - returns).pow(2))
    return 0.5 * err.mean()


def diagonal_gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """log N(a; mean, diag(exp(log_std)^2)) summed over action dims: ``[B, A] -> [B]`` (torch tensors, or
    numpy arrays for the rollout's steps)."""
    exp = np.exp if isinstance(log_std, np.ndarray) else torch.exp
    z = (action - mean) * exp(-log_std)
    return (-0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def diagonal_gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """H = sum_i (log sigma_i + 1/2 log(2 pi e)): ``[..., A] -> [...]``."""
    return (log_std + 0.5 * math.log(2 * math.pi * math.e)).sum(-1)
