"""TD3's equations as pure functions of tensors (Fujimoto et al. 2018, arXiv:1802.09477).

Shapes: ``B`` batch, ``A`` action dims, ``N`` critics. ``discount = gamma * (1 - terminated)``.
The critic loss and the critic aggregation are SAC's (``softac.losses.sac``): the same equations.
"""

from __future__ import annotations

import torch


def target_policy_smoothing(target_action: torch.Tensor, noise: torch.Tensor, noise_clip: float) -> torch.Tensor:
    """a~ = clip(mu_targ(s') + clip(eps, -c, c), -1, 1),  eps ~ N(0, sigma^2)   (paper eq. 15).

    ``noise`` is eps, drawn by the caller, so the function is testable on fixed numbers.  ``[B, A]``
    """
    return (target_action + noise.clamp(-noise_clip, noise_clip)).clamp(-1.0, 1.0)


def clipped_double_q_target(reward: torch.Tensor, discount: torch.Tensor, next_q: torch.Tensor) -> torch.Tensor:
    """y = r + gamma (1 - d) min_i Q_targ,i(s', a~)   (paper eq. 10, with a~ from eq. 15).

    ``next_q: [B]`` is the already aggregated target value (min over critics for TD3; DDPG has one critic).
    """
    return reward + discount * next_q


def deterministic_policy_loss(q_pi: torch.Tensor) -> torch.Tensor:
    """J_mu = -E_s[ Q_1(s, mu(s)) ]: the deterministic policy gradient ascends the first critic   (eq. 6)."""
    return -q_pi.mean()
