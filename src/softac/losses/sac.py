"""SAC's equations as pure functions of tensors (Haarnoja et al. 2018, arXiv:1812.05905).

Shapes: ``B`` batch, ``A`` action dims, ``N`` critics. ``discount = gamma * (1 - terminated)``:
a time limit is not a termination, so truncated transitions keep their bootstrap.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

LOG2 = math.log(2.0)


def squashed_gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """log pi(a|s) for a = tanh(u), u ~ N(mean, exp(log_std)^2)  (paper eq. 26).

    log pi(a|s) = sum_i [ log N(u_i; mean_i, std_i) - log(1 - tanh(u_i)^2) ],
    with log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)) for numerical stability.  ``[B, A] -> [B]``
    """
    z = (u - mean) * torch.exp(-log_std)
    gaussian = -0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
    log_det = 2.0 * (LOG2 - u - F.softplus(-2.0 * u))
    return (gaussian - log_det).sum(-1)


def aggregate(q: torch.Tensor, how: str) -> torch.Tensor:
    """Combine the critics ``q: [N, B] -> [B]`` by min (clipped double Q), mean or median."""
    if how == "min":
        return q.min(0).values
    if how == "mean":
        return q.mean(0)
    if how == "median":
        # For an even N the median is the mean of the two middle values (torch.median would take the lower).
        s = q.sort(0).values
        n = q.shape[0]
        return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])
    raise ValueError(f"unknown aggregation {how!r}")


def soft_target(reward: torch.Tensor, discount: torch.Tensor, next_q: torch.Tensor,
                next_log_prob: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """y = r + gamma (1 - d) (Q_targ(s', a') - alpha log pi(a'|s')),  a' ~ pi(.|s')   (eq. 3, 5)."""
    return reward + discount * (next_q - alpha * next_log_prob)


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """E over the last axis, counting only the steps with ``mask`` 1 (a window's padding and burn-in carry no
    loss; ``mask: [B]``); ``mask`` None: the plain mean."""
    if mask is None:
        return x.mean(-1)
    return (x * mask).sum(-1) / mask.sum().clamp(min=1.0)


def critic_loss(q: torch.Tensor, y: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """J_Q = sum_i E[ 1/2 (Q_i(s, a) - y)^2 ]   (eq. 5);  ``q: [N, B]``, ``y: [B]``, ``mask: [B]`` (see masked_mean)."""
    return masked_mean(0.5 * (q - y).pow(2), mask).sum()


def state_prediction_loss(predicted: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
    """J_s = E[ 1/2 ||g(phi(o)) - s||^2 ]: the privileged state s regressed from the image features phi(o) by the
    decoder g, an auxiliary target that makes phi carry what the critics also read as s (``[B, D]`` each)."""
    return 0.5 * (predicted - state).pow(2).sum(-1).mean()


def actor_loss(log_prob: torch.Tensor, q_pi: torch.Tensor, alpha: torch.Tensor,
               mask: torch.Tensor | None = None) -> torch.Tensor:
    """J_pi = E_s[ alpha log pi(a~|s) - Q(s, a~) ],  a~ reparameterised   (eq. 7)."""
    return masked_mean(alpha * log_prob - q_pi, mask)


def alpha_loss(log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float,
               mask: torch.Tensor | None = None) -> torch.Tensor:
    """J(alpha) = E[ -alpha (log pi(a|s) + H_bar) ], taken on log alpha   (eq. 18)."""
    return -masked_mean(log_alpha * (log_prob.detach() + target_entropy), mask)


@torch.no_grad()
def polyak_(target: list[torch.Tensor], online: list[torch.Tensor], tau: float) -> None:
    """theta_targ <- (1 - tau) theta_targ + tau theta, in place, all tensors in one foreach call."""
    torch._foreach_lerp_(target, online, tau)
