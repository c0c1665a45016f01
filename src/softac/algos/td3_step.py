"""TD3's (and DDPG's) update as pure functions of tensors: the algorithm box of Fujimoto et al. 2018 over
``softac.losses``, gradients from autograd, eager or compiled (see ``softac.algos.sac_step``). Two steps, since the
actor's is delayed (``algo.policy_delay``): the critics' step, and the actor's step with the targets' Polyak step.

It runs where both nets are fused MLPs over flat encoders with plain fused Adams over exactly their weights (every
state-vector task); image encoders take ``TD3Learner._update`` through the nets' modules.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import torch

from softac.fast.adam import ScheduledInputs, adam_, adam_constants, adam_tensors
from softac.fast.compiled import CompiledStep
from softac.fast.update import HandWritten, fused_nets_fit
from softac.losses.sac import aggregate, critic_loss, polyak_
from softac.losses.td3 import clipped_double_q_target, deterministic_policy_loss, target_policy_smoothing
from softac.nets.fused import fused_mlp


@dataclass(frozen=True)
class TD3Spec:
    """Everything static about one TD3's update: Python constants that a compiled step specialises on."""

    activation: str
    aggregation: str
    n_act: int
    dtype: torch.dtype  # the matmul dtype of the fused MLPs
    tau: float
    target_noise: float
    target_noise_clip: float
    adam: tuple  # (beta1, beta2, eps, weight_decay) of the actor's and the critics' optimizers


def td3_critic_step(spec: TD3Spec, critic, critic_target, actor_target, x_actor_next, x_critic, x_target_next,
                    action, reward, discount, noise, lr) -> dict[str, torch.Tensor]:
    """The critics' step: minimise J_Q toward y = r + gamma (1 - d) agg_i Q_targ,i(s', clip(mu_targ(s') + clip(eps))).

    ``critic``: ``(masters, exp_avgs, exp_avg_sqs, steps)``; ``critic_target`` / ``actor_target``: masters
    (weights then biases, fp32); ``noise``: N(0, 1) draws ``[B, A]`` for the smoothing (None without it); ``lr``: the
    critics' learning rate, a 0-dim tensor (an input, so that a schedule compiles nothing again)."""
    with torch.no_grad():
        next_action = torch.tanh(fused_mlp(spec.activation, x_actor_next, actor_target, spec.dtype))
        if spec.target_noise > 0:
            next_action = target_policy_smoothing(next_action, spec.target_noise * noise, spec.target_noise_clip)
        next_q = fused_mlp(spec.activation, torch.cat([x_target_next, next_action], -1), critic_target,
                           spec.dtype).squeeze(-1)
        y = clipped_double_q_target(reward, discount, aggregate(next_q, spec.aggregation))
    with torch.enable_grad():
        q = fused_mlp(spec.activation, torch.cat([x_critic, action], -1), critic[0], spec.dtype).squeeze(-1)
        loss_q = critic_loss(q, y)
        grads = torch.autograd.grad(loss_q, critic[0])
    with torch.no_grad():
        adam_(critic[0], grads, *critic[1:], lr, *spec.adam[1])
    return {"loss_q": loss_q.detach(), "q": q.detach().mean()}


def td3_actor_step(spec: TD3Spec, actor, critic, actor_target, critic_target, x_actor, x_critic, lr) -> torch.Tensor:
    """The actor's step up Q_1(s, mu(s)) (the stepped critics, frozen), then the Polyak step of both targets.

    ``actor``: ``(masters, exp_avgs, exp_avg_sqs, steps)``; ``critic`` and the targets: masters; ``lr``: the actor's
    learning rate (a 0-dim tensor). Returns J_mu."""
    with torch.enable_grad():
        mu = torch.tanh(fused_mlp(spec.activation, x_actor, actor[0], spec.dtype))
        first = [w[:1] for w in critic]  # the first critic
        q_pi = fused_mlp(spec.activation, torch.cat([x_critic, mu], -1), first, spec.dtype, train=False)
        loss_pi = deterministic_policy_loss(q_pi[0, :, 0])
        grads = torch.autograd.grad(loss_pi, actor[0])
    with torch.no_grad():
        adam_(actor[0], grads, *actor[1:], lr, *spec.adam[0])
        polyak_([*actor_target, *critic_target], [*actor[0], *critic], spec.tau)
    return loss_pi.detach()


class TD3Update(HandWritten):
    """TD3's critic and actor steps through ``td3_critic_step`` / ``td3_actor_step``, eager or compiled."""

    @classmethod
    def fits(cls, td3) -> bool:
        """Fused MLPs over flat encoders, each net's optimizer a plain fused Adam over exactly its weights."""
        return fused_nets_fit([(td3.actor, td3.actor_opt), (td3.critic, td3.critic_opt)])

    def __init__(self, td3):
        cfg = td3.cfg
        self.td3 = td3
        self.spec = TD3Spec(cfg.activation, cfg.aggregation, td3.actor.fused.weights[-1].shape[0], td3.actor.fused.dtype,
                            cfg.tau, cfg.target_noise, cfg.target_noise_clip,
                            (adam_constants(td3.actor_opt), adam_constants(td3.critic_opt)))
        name = "DDPG" if (cfg.n_critics, cfg.policy_delay, cfg.target_noise) == (1, 1, 0.0) else "TD3"
        self._critic_step = CompiledStep(partial(td3_critic_step, self.spec), f"{name} critic step", autograd=True)
        self._actor_step = CompiledStep(partial(td3_actor_step, self.spec), f"{name} actor step", autograd=True)
        self.steps = (self._critic_step, self._actor_step)
        self.scheduled = ScheduledInputs(lambda: (td3.actor_opt.param_groups[0]["lr"],
                                                  td3.critic_opt.param_groups[0]["lr"]), td3.device)

    def __call__(self, batch, actor_step: bool) -> dict[str, torch.Tensor]:
        """The critics' step; with ``actor_step`` then the actor's and the targets' Polyak step (``loss_pi``)."""
        metrics = self._critic(batch)
        if actor_step:
            metrics["loss_pi"] = self._actor(batch)
        return metrics

    def _critic(self, batch) -> dict[str, torch.Tensor]:
        td3 = self.td3
        critic = td3.critic.fused._masters
        # The smoothing noise is drawn where the module update draws it, so both take the same numbers.
        noise = torch.randn_like(batch.action) if self.spec.target_noise > 0 else None
        with torch.no_grad():
            metrics = self._critic_step((critic, *adam_tensors(td3.critic_opt, critic)),
                                        td3.critic_target.fused._masters, td3.actor_target.fused._masters,
                                        td3.actor_target.encoder(batch.next_obs), td3.critic.encoder(batch.obs),
                                        td3.critic_target.encoder(batch.next_obs), batch.action, batch.reward,
                                        batch.discount, noise, self.scheduled()[1])
        # (compiled kernels and torch's fused Adam do not bump version counters, which the fused MLPs'
        # low-precision copies read)
        torch.autograd.graph.increment_version(critic)
        return metrics

    def _actor(self, batch) -> torch.Tensor:
        td3 = self.td3
        actor, critic = td3.actor.fused._masters, td3.critic.fused._masters
        targets = [td3.actor_target.fused._masters, td3.critic_target.fused._masters]
        with torch.no_grad():
            loss_pi = self._actor_step((actor, *adam_tensors(td3.actor_opt, actor)), critic, *targets,
                                       td3.actor.encoder(batch.obs), td3.critic.encoder(batch.obs),
                                       self.scheduled()[0])
        torch.autograd.graph.increment_version(actor + targets[0] + targets[1])
        return loss_pi
