"""What SAC's critic ensemble outputs mean, one small class per kind over ``softac.losses``: N expected Q-values
(SAC, Haarnoja et al. 2018) or N distributions of M quantiles (TQC, Kuznetsov et al. 2020). Each kind gives the
four pieces of the update that depend on it: the critics' outputs as values, the target y, the critic loss J_Q and
the value the actor maximises. The reference update (``SACLearner.update``) and the single-source step
(``softac.algos.sac_step``) both call them, so a kind is written once; CrossQ (``softac.losses.crossq``) is a way
of running either kind's critics, not a kind.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from softac.losses.sac import aggregate, critic_loss, soft_target
from softac.losses.tqc import mean_quantile, quantile_critic_loss, quantile_critic_loss_fused, \
    truncated_quantile_target


@dataclass(frozen=True)
class ExpectedCritics:
    """N critics of expected return, aggregated by ``aggregation`` (``algo.aggregation``: min, mean or median)."""

    aggregation: str

    def values(self, out: torch.Tensor) -> torch.Tensor:
        """The ensemble's ``[N, B, 1]`` outputs as Q ``[N, B]``."""
        return out.squeeze(-1)

    def target(self, reward, discount, next_q, next_log_prob, alpha) -> torch.Tensor:
        """y = r + gamma (1 - d)(agg_i Q_targ,i(s', a') - alpha log pi(a'|s')), ``[B]`` (eq. 3)."""
        return soft_target(reward, discount, aggregate(next_q, self.aggregation), next_log_prob, alpha)

    def loss(self, q: torch.Tensor, y: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """J_Q: each critic's squared TD error, summed over critics."""
        return critic_loss(q, y, mask)

    def policy_value(self, q_pi: torch.Tensor) -> torch.Tensor:
        """agg_i Q_i(s, a~), what J_pi maximises ``[B]``."""
        return aggregate(q_pi, self.aggregation)


@dataclass(frozen=True)
class QuantileCritics:
    """TQC: N critics of M quantiles each; the target drops ``drop_per_critic`` x N of the pooled atoms
    (``algo.top_quantiles_to_drop``)."""

    drop_per_critic: int
    # J_Z through the custom op whose forward also computes its gradient (``quantile_critic_loss_fused``), where no
    # mask is given: the single-source step's choice (its compiled backward would otherwise keep every pair)
    fused_loss: bool = False

    def values(self, out: torch.Tensor) -> torch.Tensor:
        """The ensemble's outputs are the quantiles ``[N, B, M]`` themselves."""
        return out

    def target(self, reward, discount, next_q, next_log_prob, alpha) -> torch.Tensor:
        """The ``[B, kN]`` atoms left of the pooled quantiles of (s', a')."""
        return truncated_quantile_target(reward, discount, next_q, next_log_prob, alpha, self.drop_per_critic)

    def loss(self, q: torch.Tensor, y: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """The quantile Huber loss of every quantile against every atom of y."""
        if self.fused_loss and mask is None:
            return quantile_critic_loss_fused(q, y)
        return quantile_critic_loss(q, y, mask)

    def policy_value(self, q_pi: torch.Tensor) -> torch.Tensor:
        """The mean over every critic's quantiles ``[B]`` (no truncation)."""
        return mean_quantile(q_pi)


def critics_of(cfg) -> ExpectedCritics | QuantileCritics:
    """The critic kind of a SAC config (``algo.critic``: ``ensemble`` or ``quantile``)."""
    return QuantileCritics(cfg.top_quantiles_to_drop) if cfg.critic == "quantile" else ExpectedCritics(cfg.aggregation)
