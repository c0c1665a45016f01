"""CrossQ's critics in the single-source SAC step (Bhatt, Palenicek et al., ICLR 2024): batch-renormalised critics and
no target critics. One of the two ways ``softac.algos.sac_step`` runs its critics (the other is
``sac_step.TargetCritics``); the critic kind (expected Q or TQC's quantiles, ``softac.algos.critics``) is
independent of it.

Q(s, a) and Q(s', a') are one training-mode pass of ``softac.nets.heads.batch_renorm_mlp`` (the critic module's
own forward) over the stacked batch, so the renormalisation sees the mixture of the two distributions and moves the
running statistics in place; y reads its s' rows with the gradient stopped (``softac.losses.crossq``). The actor's
Q(s, a~) reads the running statistics in eval mode, its gradient reaching a~ only. With no target critics there is
no Polyak step.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from softac.fast.adam import is_plain_fused_adam
from softac.fast.update import fused_nets_fit
from softac.nets.encoders import FlatEncoder
from softac.nets.heads import batch_renorm_mlp


@dataclass(frozen=True)
class CrossQCritics:
    """How the step runs CrossQ's critics: ``settings`` are ``batch_renorm_mlp``'s constants (momentum, warm-up,
    eps, matmul dtype; ``QEnsemble.batch_renorm_settings``). ``critic``: the critics' params; ``stats``: their
    running statistics and counts (``QEnsemble.batch_renorm_tensors``), which stand where target critics would."""

    settings: tuple

    @staticmethod
    def fits(sac) -> bool:
        """The critics' batch-renormalised modules over a flat encoder, their optimiser a plain fused Adam over
        exactly their parameters; the actor a fused MLP as ``TargetCritics`` wants it."""
        critic, ids = sac.critic, lambda ps: {id(p) for p in ps}
        extra = [sac.alpha_opt] if sac.alpha_opt is not None else []
        return (isinstance(critic.encoder, FlatEncoder) and critic.batch_renorm is not None and critic.fused is None
                and ids(p for g in sac.critic_opt.param_groups for p in g["params"]) == ids(critic.parameters())
                and is_plain_fused_adam(sac.critic_opt) and fused_nets_fit([(sac.actor, sac.actor_opt)], extra))

    @staticmethod
    def tensors(sac, batch) -> tuple[list[torch.Tensor], list[torch.Tensor], torch.Tensor]:
        """(critic params, running statistics, the critics' encoding of s')."""
        critic, stats = sac.critic.batch_renorm_tensors()
        return critic, stats, sac.critic.encoder(batch.next_obs)

    @staticmethod
    def noise(b: int, n_act: int, device) -> torch.Tensor:
        """a~'s noise and then a''s, drawn as ``SACLearner.update`` draws them for CrossQ ``[2B, A]``."""
        return torch.cat([torch.randn(b, n_act, device=device) for _ in range(2)])

    def _pass(self, spec, critic, stats, x: torch.Tensor, training: bool) -> torch.Tensor:
        return spec.critics.values(batch_renorm_mlp(spec.activation, x, critic, stats, training, *self.settings))

    def q_values(self, spec, critic, stats, x_q: torch.Tensor, x_next: torch.Tensor, x_pi: torch.Tensor | None):
        """Q(s, a) (trained), Q(s', a') (no gradient) from one training-mode pass, and with ``x_pi`` Q(s, a~) at
        the same weights on the running statistics it moved."""
        b = x_q.shape[0]
        both = self._pass(spec, critic, stats, torch.cat([x_q, x_next]), training=True)
        q_pi = None if x_pi is None else self.policy_q(spec, critic, stats, x_pi)
        return both[:, :b], both[:, b:].detach(), q_pi

    def policy_q(self, spec, critic, stats, x_pi: torch.Tensor) -> torch.Tensor:
        """Q(s, a~) in eval mode (the running statistics), gradients to a~ only."""
        return self._pass(spec, [p.detach() for p in critic], stats, x_pi, training=False)

    def after_step(self, spec, stats, critic) -> None:
        """No target critics: nothing to average."""
