"""One SAC update as a pure function of tensors: the algorithm box of Haarnoja et al. 2018 over ``softac.losses``,
its gradients from autograd, eager or compiled (``torch.compile`` of the whole step: forward, backward, Adam and
Polyak in one graph).

Arguments: the networks' fp32 master weights, their Adam state (torch's own tensors, so a checkpoint and a later
``opt.step()`` read what the step wrote), the encoded batch, the reparameterisation noise, and the values a schedule
moves (learning rates, the target entropy) as 0-dim tensors, so that a new value compiles nothing again. Everything
static is the ``SACSpec``. TQC is the same update with a quantile critic (``SACSpec.drop_quantiles``).

The nets run as the fused MLP custom op (``softac.nets.fused``, one autograd node per net with its own backward):
its ``weight_grad_rows`` lets one pass over stacked rows serve a loss that trains the weights and one that only
differentiates through the net, which is how pi(.|s) and pi(.|s') are one actor pass, and Q(s, a) and Q(s, a~) one
critic pass under ``actor_update: simultaneous``.

It runs where both nets are fused MLPs over flat encoders and every optimiser is a plain fused Adam over exactly its
net's weights (every state-vector task); image encoders, recurrent SAC, CrossQ's batch-renormalised critics and the
auxiliary losses take ``SACLearner.update`` through the nets' modules.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import torch

from softac.fast.adam import ScheduledInputs, adam_, adam_constants, adam_tensors
from softac.fast.compiled import CompiledStep
from softac.fast.update import HandWritten, fused_nets_fit
from softac.losses.sac import actor_loss, aggregate, alpha_loss, critic_loss, polyak_, soft_target, \
    squashed_gaussian_log_prob
from softac.losses.tqc import mean_quantile, quantile_critic_loss, truncated_quantile_target
from softac.nets.fused import fused_mlp


@dataclass(frozen=True)
class SACSpec:
    """Everything static about one SAC's update: Python constants that a compiled step specialises on."""

    activation: str
    aggregation: str
    actor_update: str
    n_act: int
    log_std_min: float
    log_std_max: float
    reward_scale: float
    dtype: torch.dtype  # the matmul dtype of the fused MLPs
    tau: float
    learn_alpha: bool
    adam: tuple  # (beta1, beta2, eps, weight_decay) of the actor's, the critics' and alpha's optimizers
    drop_quantiles: int | None = None  # TQC: quantiles dropped per critic from the target; None: expected critics


def _net(spec: SACSpec, masters, x: torch.Tensor, weight_grad_rows: int | None = None,
         train: bool = True) -> torch.Tensor:
    """A fused MLP (weights then biases in ``masters``) on ``x``: fp32 outputs, matmuls in ``spec.dtype``;
    ``train`` False: gradients reach ``x`` only (the frozen critics of the actor's loss)."""
    return fused_mlp(spec.activation, x, masters, spec.dtype, weight_grad_rows, train)


def _critic(spec: SACSpec, out: torch.Tensor) -> torch.Tensor:
    """The critics' ``[N, B, outputs]`` as Q ``[N, B]``, or TQC's quantiles ``[N, B, M]``."""
    return out if spec.drop_quantiles is not None else out.squeeze(-1)


def _target(spec: SACSpec, reward, discount, next_q, next_log_prob, alpha) -> torch.Tensor:
    """y: aggregated Q ``[B]`` (eq. 3), or TQC's truncated atoms ``[B, K]``."""
    if spec.drop_quantiles is not None:
        return truncated_quantile_target(reward, discount, next_q, next_log_prob, alpha, spec.drop_quantiles)
    return soft_target(reward, discount, aggregate(next_q, spec.aggregation), next_log_prob, alpha)


def _critic_loss(spec: SACSpec, q: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return quantile_critic_loss(q, y) if spec.drop_quantiles is not None else critic_loss(q, y)


def _policy_value(spec: SACSpec, q_pi: torch.Tensor) -> torch.Tensor:
    return mean_quantile(q_pi) if spec.drop_quantiles is not None else aggregate(q_pi, spec.aggregation)


def sac_step(spec: SACSpec, actor, critic, target, alpha_state, x_actor, x_actor_next, x_critic, x_target_next,
             action, reward, discount, eps, scheduled) -> dict[str, torch.Tensor]:
    """One SAC update, written in place into the tensors.

    ``actor`` / ``critic``: ``(masters, exp_avgs, exp_avg_sqs, steps)``, masters being a fused MLP's weights then
    biases (fp32, requiring grad); ``target``: the target critics' masters; ``alpha_state``: ``(log_alpha,
    exp_avg, exp_avg_sq, step)``; ``x_*``: encoded observations; ``eps``: the noise of pi(.|s) and pi(.|s'),
    ``[2B, A]``; ``scheduled``: the actor's, the critics' and alpha's learning rates and the target entropy.
    Returns the metrics (tensors, no host sync)."""
    b, n_act = action.shape[0], spec.n_act
    log_alpha = alpha_state[0]
    alpha = log_alpha.detach().exp()
    lr_actor, lr_critic, lr_alpha = [(lr, *(constants or ())) for lr, constants in zip(scheduled[:3], spec.adam)]
    target_entropy = scheduled[3]
    with torch.enable_grad():
        # a~ ~ pi(.|s) and a' ~ pi(.|s') from one actor pass; only rows :B train the actor.
        out = _net(spec, actor[0], torch.cat([x_actor, x_actor_next]), weight_grad_rows=b)
        mean, log_std = out[:, :n_act], out[:, n_act:].clamp(spec.log_std_min, spec.log_std_max)
        u = mean + log_std.exp() * eps
        a = torch.tanh(u)
        log_prob_both = squashed_gaussian_log_prob(mean, log_std, u)
        log_prob, next_log_prob = log_prob_both[:b], log_prob_both[b:].detach()
        # y = r + gamma (1 - d)(agg_i Q_targ,i(s', a') - alpha log pi(a'|s')), or TQC's truncated atoms.
        with torch.no_grad():
            next_q = _critic(spec, _net(spec, target, torch.cat([x_target_next, a[b:]], -1)))
            y = _target(spec, spec.reward_scale * reward, discount, next_q, next_log_prob, alpha)
        x_q, x_pi = torch.cat([x_critic, action], -1), torch.cat([x_critic, a[:b]], -1)
        if spec.actor_update == "simultaneous":
            # Every loss at the same parameters: Q(s, a) and Q(s, a~) in one critic pass, whose rows B: reach
            # a~ only; one backward of J_Q + J_pi + J(alpha), each loss reaching only its own parameters.
            q_both = _critic(spec, _net(spec, critic[0], torch.cat([x_q, x_pi]), weight_grad_rows=b))
            q, q_pi = q_both[:, :b], q_both[:, b:]
            loss_q = _critic_loss(spec, q, y)
            loss_pi = actor_loss(log_prob, _policy_value(spec, q_pi), alpha)
            loss_alpha = alpha_loss(log_alpha, log_prob, target_entropy)
            losses = loss_q + loss_pi + (loss_alpha if spec.learn_alpha else 0.0)
            params = [*critic[0], *actor[0], *([log_alpha] if spec.learn_alpha else [])]
            grads = torch.autograd.grad(losses, params)
            n_c = len(critic[0])
            with torch.no_grad():
                adam_(critic[0], grads[:n_c], *critic[1:], *lr_critic)
            grad_actor, grad_alpha = grads[n_c:n_c + len(actor[0])], grads[n_c + len(actor[0]):]
        else:
            # The critics' step first; J_pi then reads the stepped critics, frozen.
            q = _critic(spec, _net(spec, critic[0], x_q))
            loss_q = _critic_loss(spec, q, y)
            grad_critic = torch.autograd.grad(loss_q, critic[0])
            with torch.no_grad():
                adam_(critic[0], grad_critic, *critic[1:], *lr_critic)
            q_pi = _critic(spec, _net(spec, critic[0], x_pi, train=False))
            loss_pi = actor_loss(log_prob, _policy_value(spec, q_pi), alpha)
            loss_alpha = alpha_loss(log_alpha, log_prob, target_entropy)
            grads = torch.autograd.grad(loss_pi + (loss_alpha if spec.learn_alpha else 0.0),
                                        [*actor[0], *([log_alpha] if spec.learn_alpha else [])])
            grad_actor, grad_alpha = grads[:len(actor[0])], grads[len(actor[0]):]
    adam_(actor[0], grad_actor, *actor[1:], *lr_actor)
    metrics = {"loss_q": loss_q.detach(), "loss_pi": loss_pi.detach(), "alpha": alpha, "q": q.detach().mean(),
               "entropy": -log_prob.detach().mean()}
    if spec.learn_alpha:
        adam_([log_alpha], grad_alpha, *([t] for t in alpha_state[1:]), *lr_alpha)
        metrics["loss_alpha"] = loss_alpha.detach()
    polyak_(target, critic[0], spec.tau)
    return metrics


class SACUpdate(HandWritten):
    """``SACLearner.update`` through ``sac_step``, eager or compiled (``compile()``: Inductor turns the step's ~200
    small ops around the matmuls, its backward and Adam into a few C++ kernels)."""

    @classmethod
    def fits(cls, sac) -> bool:
        """Fused MLPs over flat encoders, each net's optimizer over exactly its weights (alpha's apart); an actor
        step at every critic step (``algo.policy_delay`` 1)."""
        return sac.cfg.policy_delay == 1 and fused_nets_fit([(sac.actor, sac.actor_opt), (sac.critic, sac.critic_opt)],
                                                            [sac.alpha_opt] if sac.alpha_opt is not None else [])

    def __init__(self, sac):
        cfg = sac.cfg
        self.sac = sac
        alpha_hyper = adam_constants(sac.alpha_opt) if sac.alpha_opt is not None else None
        self.spec = SACSpec(cfg.activation, cfg.aggregation, cfg.actor_update, sac.actor.fused.weights[-1].shape[0] // 2,
                            sac.actor.log_std_min, sac.actor.log_std_max, cfg.reward_scale, sac.actor.fused.dtype,
                            cfg.tau, sac.alpha_opt is not None,
                            (adam_constants(sac.actor_opt), adam_constants(sac.critic_opt), alpha_hyper),
                            cfg.top_quantiles_to_drop if cfg.critic == "quantile" else None)
        self.step = CompiledStep(partial(sac_step, self.spec), "SAC update", autograd=True)
        self.steps = (self.step,)
        lr = lambda opt: opt.param_groups[0]["lr"] if opt is not None else 0.0
        self.scheduled = ScheduledInputs(lambda: (lr(sac.actor_opt), lr(sac.critic_opt), lr(sac.alpha_opt),
                                                  sac.target_entropy), sac.log_alpha.device)

    def __call__(self, batch) -> dict[str, torch.Tensor]:
        sac = self.sac
        actor, critic, target = sac.actor.fused._masters, sac.critic.fused._masters, sac.critic_target.fused._masters
        la = sac.log_alpha
        alpha_state = (la, *([t[0] for t in adam_tensors(sac.alpha_opt, [la])] if sac.alpha_opt is not None else []))
        eps = torch.randn(2 * batch.action.shape[0], self.spec.n_act, device=batch.action.device)
        with torch.no_grad():
            args = ((actor, *adam_tensors(sac.actor_opt, actor)), (critic, *adam_tensors(sac.critic_opt, critic)),
                    target, alpha_state, sac.actor.encoder(batch.obs), sac.actor.encoder(batch.next_obs),
                    sac.critic.encoder(batch.obs), sac.critic_target.encoder(batch.next_obs), batch.action,
                    batch.reward, batch.discount, eps, self.scheduled())
            metrics = self.step(*args)
        # Compiled kernels and torch's fused Adam write the tensors without bumping their version counters, which
        # the fused MLPs' low-precision copies (used by autograd callers such as export) rely on.
        torch.autograd.graph.increment_version(actor + critic + target + [la])
        return metrics
