"""TQC's equations as pure functions of tensors (Kuznetsov et al. 2020, "Controlling Overestimation Bias with
Truncated Mixture of Continuous Distributional Quantile Critics", arXiv:2005.04269).

Shapes: ``B`` batch, ``N`` critics, ``M`` quantiles per critic, ``K = N (M - d)`` target atoms kept (``d`` dropped per
critic). Critic ``n`` outputs the quantiles theta_n^m(s, a) at the fractions tau_m = (2m - 1) / 2M, m = 1..M.
``discount = gamma * (1 - terminated)``, as in :mod:`softac.losses.sac`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from softac.losses.sac import masked_mean


def quantile_fractions(m: int, device=None) -> torch.Tensor:
    """tau_m = (2m - 1) / 2M, m = 1..M: the midpoints of M equal probability bins ``[M]``."""
    return (torch.arange(m, device=device, dtype=torch.float32) + 0.5) / m


def truncated_quantile_target(reward: torch.Tensor, discount: torch.Tensor, next_quantiles: torch.Tensor,
                              next_log_prob: torch.Tensor, alpha: torch.Tensor, drop_per_critic: int) -> torch.Tensor:
    """The target atoms y_i = r + gamma (1 - d) (z_(i)(s', a') - alpha log pi(a'|s')), i = 1..kN.

    z_(i) are the N M quantiles theta_n^m(s', a') of the target critics pooled and sorted in ascending order; the
    largest ``drop_per_critic`` x N are dropped (the truncation that controls overestimation), the
    ``K = N (M - drop_per_critic)`` smallest kept.  ``next_quantiles: [N, B, M] -> [B, K]``, the K atoms of a row
    in no particular order: J_Z sums over them, so the kept set is found by a partial selection (``topk``, ~10x
    faster than sorting a [256, 50] batch on a CPU) instead of a sort.
    """
    n, b, m = next_quantiles.shape
    pooled = next_quantiles.permute(1, 0, 2).reshape(b, n * m)
    kept = pooled if drop_per_critic == 0 else pooled.topk(n * (m - drop_per_critic), -1, largest=False,
                                                             sorted=False).values
    return reward.unsqueeze(-1) + discount.unsqueeze(-1) * (kept - alpha * next_log_prob.unsqueeze(-1))


def quantile_huber(u: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """rho_tau(u) = |tau - 1{u < 0}| L(u), with the Huber loss L(u) = u^2 / 2 for |u| <= 1, |u| - 1/2 beyond
    (QR-DQN's quantile Huber loss with kappa = 1, as TQC takes it); ``u = y - theta`` (target minus estimate),
    ``tau`` broadcast to it."""
    # (torch's huber_loss and a pick of tau or 1 - tau, which carries no gradient: its backward is one fused pass
    # under torch.compile, where abs, where and the indicator's product were several)
    return torch.where(u < 0, 1.0 - tau, tau) * F.huber_loss(u, torch.zeros_like(u), reduction="none", delta=1.0)


def quantile_critic_loss(quantiles: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None
                         ) -> torch.Tensor:
    """J_Z = sum_n E_B[ 1/(K M) sum_{m=1}^M sum_{i=1}^K rho_{tau_m}(y_i - theta_n^m(s, a)) ]:
    every online quantile of every critic against every target atom; each critic's loss is a mean over its M x K
    pairs, the critics' losses summed (as SAC's ``critic_loss`` sums its critics' losses; sb3-contrib's TQC takes the
    mean over critics too, 1/N of this).  ``quantiles: [N, B, M]``, ``target: [B, K]`` (no gradient); ``mask: [B]``:
    E_B counts only the steps with mask 1 (a window's padding and burn-in carry no loss, as in ``critic_loss``)."""
    tau = quantile_fractions(quantiles.shape[-1], quantiles.device).view(1, 1, -1, 1)
    u = target.detach()[None, :, None, :] - quantiles.unsqueeze(-1)  # [N, B, M, K]
    return masked_mean(quantile_huber(u, tau).mean((2, 3)), mask).sum()


def quantile_critic_loss_and_grad(quantiles: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """J_Z (``quantile_critic_loss``, no mask) and its gradient written out, for the hand-written update and the
    custom op ``quantile_critic_loss_fused``, from one ``[N, B, M, K]`` tensor of pairs:
    dJ_Z / dtheta_n^m = -1/(B M K) sum_i |tau_m - 1{u_i < 0}| clamp(u_i, -1, 1), u_i = y_i - theta_n^m (the Huber loss's derivative is u inside [-1, 1], its sign outside).
    ``quantiles: [N, B, M]``, ``target: [B, K]`` -> (scalar, ``[N, B, M]``)"""
    _, b, m = quantiles.shape
    tau = quantile_fractions(m, quantiles.device).view(1, 1, -1, 1)
    u = target[None, :, None, :] - quantiles.unsqueeze(-1)
    weight = (tau - (u < 0).to(u.dtype)).abs()
    small = u.abs() <= 1.0
    loss = (weight * torch.where(small, 0.5 * u * u, u.abs() - 0.5)).mean((1, 2, 3)).sum()
    return loss, -(weight * u.clamp(-1.0, 1.0)).sum(-1) / (b * m * target.shape[-1])


class _QuantileCriticLoss(torch.autograd.Function):
    """J_Z as one autograd node whose forward also computes dJ_Z / dtheta (``quantile_critic_loss_and_grad``), so
    its backward is a product with that saved ``[N, B, M]`` gradient: autograd of the pointwise loss would keep a
    ``[N, B, M, K]`` tensor of pairs (2.4 MB for TQC's 2 x 25 quantiles and 46 atoms at batch 256) from the forward
    to the backward, where this needs only the ``[N, B, M]`` gradient after the forward (BENCHMARKS.md: the gate)."""

    @staticmethod
    def forward(ctx, quantiles: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        loss, grad = quantile_critic_loss_and_grad(quantiles, target.detach())
        ctx.save_for_backward(grad)
        return loss

    @staticmethod
    def backward(ctx, grad_loss: torch.Tensor):
        (grad,) = ctx.saved_tensors
        return grad_loss * grad, None


def quantile_critic_loss_fused(quantiles: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``quantile_critic_loss`` (no mask) with its gradient from ``quantile_critic_loss_and_grad``: the same value
    and gradient (tests/test_tqc.py), for the compiled step, where it is the faster of the two."""
    return _QuantileCriticLoss.apply(quantiles, target)


def mean_quantile(quantiles: torch.Tensor) -> torch.Tensor:
    """Q(s, a) = 1/(N M) sum_n sum_m theta_n^m(s, a): what the actor maximises (every critic, no truncation)
    ``[N, B, M] -> [B]``."""
    return quantiles.mean((0, 2))
