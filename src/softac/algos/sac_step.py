"""One SAC update as a pure function of tensors: the algorithm box of Haarnoja et al. 2018 over ``softac.losses``,
its gradients from autograd, eager or compiled (``torch.compile`` of the whole step: forward, backward, Adam and
Polyak in one graph).

Arguments: the networks' fp32 master weights, their Adam state (torch's own tensors, so a checkpoint and a later
``opt.step()`` read what the step wrote), the encoded batch, the reparameterisation noise, and the values a schedule
moves (learning rates, the target entropy) as 0-dim tensors, so that a new value compiles nothing again. Everything
static is the ``SACSpec``. TQC is the same update with a quantile critic kind (``SACSpec.critics``,
``softac.algos.critics``: what the critics' outputs mean, their target, loss and the value the actor maximises).

The nets run as the fused MLP custom op (``softac.nets.fused``, one autograd node per net with its own backward):
its ``weight_grad_rows`` lets one pass over stacked rows serve a loss that trains the weights and one that only
differentiates through the net, which is how pi(.|s) and pi(.|s') are one actor pass, and Q(s, a) and Q(s, a~) one
critic pass under ``actor_update: simultaneous``.

How the critics run is ``SACSpec.passes``: with target critics (``TargetCritics``, below: y reads Polyak-averaged
copies) or CrossQ's batch-renormalised critics with none (``softac.algos.crossq.CrossQCritics``). ``algo.policy_delay``
> 1 is the step with ``SACSpec.actor_step`` False (the critics' step alone) between full ones.

It runs where the actor is a fused MLP, the critics a fused MLP or CrossQ's batch-renormalised ensemble, both over
flat encoders, and every optimiser is a plain fused Adam over exactly its net's weights (every state-vector task);
image encoders, recurrent SAC and the auxiliary losses take ``SACLearner.update`` through the nets' modules.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial

import torch

from softac.algos.critics import ExpectedCritics, QuantileCritics
from softac.algos.crossq import CrossQCritics
from softac.fast.adam import ScheduledInputs, adam_, adam_constants, adam_tensors
from softac.fast.compiled import CompiledStep
from softac.fast.update import HandWritten, fused_nets_fit
from softac.losses.sac import actor_loss, alpha_loss, polyak_, squashed_gaussian_log_prob
from softac.nets.fused import fused_mlp


@dataclass(frozen=True)
class SACSpec:
    """Everything static about one SAC's update: Python constants that a compiled step specialises on."""

    activation: str
    critics: ExpectedCritics | QuantileCritics  # the critic kind: softac.algos.critics
    actor_update: str
    n_act: int
    log_std_min: float
    log_std_max: float
    reward_scale: float
    dtype: torch.dtype  # the matmul dtype of the fused MLPs
    tau: float
    learn_alpha: bool
    adam: tuple  # (beta1, beta2, eps, weight_decay) of the actor's, the critics' and alpha's optimizers
    passes: TargetCritics | CrossQCritics  # how the critics run: with target critics, or CrossQ's
    # False: one of algo.policy_delay's critic-only updates (the critics' step alone, then Polyak)
    actor_step: bool = True


def _net(spec: SACSpec, masters, x: torch.Tensor, weight_grad_rows: int | None = None,
         train: bool = True) -> torch.Tensor:
    """A fused MLP (weights then biases in ``masters``) on ``x``: fp32 outputs, matmuls in ``spec.dtype``;
    ``train`` False: gradients reach ``x`` only (the frozen critics of the actor's loss)."""
    return fused_mlp(spec.activation, x, masters, spec.dtype, weight_grad_rows, train)


def _critic(spec: SACSpec, out: torch.Tensor) -> torch.Tensor:
    """The critics' ``[N, B, outputs]`` as Q ``[N, B]``, or TQC's quantiles ``[N, B, M]``."""
    return spec.critics.values(out)


@dataclass(frozen=True)
class TargetCritics:
    """How the step runs SAC's (and TQC's) critics: fused MLPs, y from target critics that ``after_step`` moves
    toward the critics (Polyak). ``critic``: the critics' masters; ``target``: the target critics'."""

    @staticmethod
    def fits(sac) -> bool:
        """Fused MLPs over flat encoders, each net's optimizer over exactly its weights (alpha's apart)."""
        extra = [sac.alpha_opt] if sac.alpha_opt is not None else []
        return fused_nets_fit([(sac.actor, sac.actor_opt), (sac.critic, sac.critic_opt)], extra)

    @staticmethod
    def tensors(sac, batch) -> tuple[list[torch.Tensor], list[torch.Tensor], torch.Tensor]:
        """(critic masters, target critic masters, the target critics' encoding of s')."""
        return sac.critic.fused._masters, sac.critic_target.fused._masters, sac.critic_target.encoder(batch.next_obs)

    @staticmethod
    def noise(b: int, n_act: int, device) -> torch.Tensor:
        """The noise of pi(.|s) and pi(.|s') ``[2B, A]``, one draw."""
        return torch.randn(2 * b, n_act, device=device)

    def q_values(self, spec: SACSpec, critic, target, x_q: torch.Tensor, x_next: torch.Tensor,
                 x_pi: torch.Tensor | None):
        """Q(s, a) (trained), Q_targ(s', a') (no gradient), and with ``x_pi`` Q(s, a~) at the same weights: one
        critic pass whose rows B: reach a~ only."""
        with torch.no_grad():
            next_q = _critic(spec, _net(spec, target, x_next))
        if x_pi is None:
            return _critic(spec, _net(spec, critic, x_q)), next_q, None
        b = x_q.shape[0]
        both = _critic(spec, _net(spec, critic, torch.cat([x_q, x_pi]), weight_grad_rows=b))
        return both[:, :b], next_q, both[:, b:]

    def policy_q(self, spec: SACSpec, critic, target, x_pi: torch.Tensor) -> torch.Tensor:
        """Q(s, a~) on the frozen critics, gradients to a~ only."""
        return _critic(spec, _net(spec, critic, x_pi, train=False))

    def after_step(self, spec: SACSpec, target, critic) -> None:
        """theta_targ <- tau theta + (1 - tau) theta_targ."""
        polyak_(target, critic, spec.tau)


def _squashed_sample(spec: SACSpec, out: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """a = tanh(mu + sigma eps) and log pi(a|s) from the actor's ``[rows, 2A]`` output."""
    mean, log_std = out[:, :spec.n_act], out[:, spec.n_act:].clamp(spec.log_std_min, spec.log_std_max)
    u = mean + log_std.exp() * eps
    return torch.tanh(u), squashed_gaussian_log_prob(mean, log_std, u)


def sac_step(spec: SACSpec, actor, critic, target, alpha_state, x_actor, x_actor_next, x_critic, x_target_next,
             action, reward, discount, eps, scheduled) -> dict[str, torch.Tensor]:
    """One SAC update, written in place into the tensors.

    ``actor`` / ``critic``: ``(masters, exp_avgs, exp_avg_sqs, steps)``, masters being a fused MLP's weights then
    biases (fp32, requiring grad; CrossQ's critics: ``QEnsemble.batch_renorm_tensors``' params); ``target``: the
    target critics' masters (CrossQ: the critics' running statistics, which its joint pass moves); ``alpha_state``:
    ``(log_alpha, exp_avg, exp_avg_sq, step)``; ``x_*``: encoded observations (CrossQ: ``x_target_next`` is the
    critics' encoding of s'); ``eps``: the noise of pi(.|s) and pi(.|s'), ``[2B, A]``; ``scheduled``: the actor's,
    the critics' and alpha's learning rates and the target entropy. ``spec.actor_step`` False: the critics' step
    alone (``algo.policy_delay``). Returns the metrics (tensors, no host sync)."""
    b = action.shape[0]
    log_alpha = alpha_state[0]
    alpha = log_alpha.detach().exp()
    lr_actor, lr_critic, lr_alpha = [(lr, *(constants or ())) for lr, constants in zip(scheduled[:3], spec.adam)]
    target_entropy = scheduled[3]
    simultaneous = spec.actor_update == "simultaneous" and spec.actor_step
    with torch.enable_grad():
        if spec.actor_step:
            # a~ ~ pi(.|s) and a' ~ pi(.|s') from one actor pass; only rows :B train the actor.
            a, log_prob_both = _squashed_sample(
                spec, _net(spec, actor[0], torch.cat([x_actor, x_actor_next]), weight_grad_rows=b), eps)
            log_prob, next_action, next_log_prob = log_prob_both[:b], a[b:].detach(), log_prob_both[b:].detach()
        else:  # the critics' step alone reads a' ~ pi(.|s') only
            with torch.no_grad():
                next_action, next_log_prob = _squashed_sample(spec, _net(spec, actor[0], x_actor_next, train=False),
                                                              eps[b:])
        x_q = torch.cat([x_critic, action], -1)
        x_pi = torch.cat([x_critic, a[:b]], -1) if spec.actor_step else None
        # Q(s, a), the next state's values and (simultaneous) Q(s, a~) at the same weights.
        q, next_q, q_pi = spec.passes.q_values(spec, critic[0], target, x_q,
                                               torch.cat([x_target_next, next_action], -1),
                                               x_pi if simultaneous else None)
        # y = r + gamma (1 - d)(agg_i Q_targ,i(s', a') - alpha log pi(a'|s')), or TQC's truncated atoms.
        with torch.no_grad():
            y = spec.critics.target(spec.reward_scale * reward, discount, next_q, next_log_prob, alpha)
        loss_q = spec.critics.loss(q, y)
        metrics = {"loss_q": loss_q.detach(), "alpha": alpha, "q": q.detach().mean()}
        if simultaneous:
            # Every loss at the same parameters: one backward of J_Q + J_pi + J(alpha), each loss reaching only
            # its own parameters.
            loss_pi = actor_loss(log_prob, spec.critics.policy_value(q_pi), alpha)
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
            grad_critic = torch.autograd.grad(loss_q, critic[0])
            with torch.no_grad():
                adam_(critic[0], grad_critic, *critic[1:], *lr_critic)
            if not spec.actor_step:
                spec.passes.after_step(spec, target, critic[0])
                return metrics
            q_pi = spec.passes.policy_q(spec, critic[0], target, x_pi)
            loss_pi = actor_loss(log_prob, spec.critics.policy_value(q_pi), alpha)
            loss_alpha = alpha_loss(log_alpha, log_prob, target_entropy)
            grads = torch.autograd.grad(loss_pi + (loss_alpha if spec.learn_alpha else 0.0),
                                        [*actor[0], *([log_alpha] if spec.learn_alpha else [])])
            grad_actor, grad_alpha = grads[:len(actor[0])], grads[len(actor[0]):]
    adam_(actor[0], grad_actor, *actor[1:], *lr_actor)
    metrics.update(loss_pi=loss_pi.detach(), entropy=-log_prob.detach().mean())
    if spec.learn_alpha:
        adam_([log_alpha], grad_alpha, *([t] for t in alpha_state[1:]), *lr_alpha)
        metrics["loss_alpha"] = loss_alpha.detach()
    spec.passes.after_step(spec, target, critic[0])
    return metrics


class SACUpdate(HandWritten):
    """``SACLearner.update`` through ``sac_step``, eager or compiled (``compile()``: Inductor turns the step's ~200
    small ops around the matmuls, its backward and Adam into a few C++ kernels). With ``algo.policy_delay`` > 1 it
    is two steps, the full one and the critics' alone (each compiled once), chosen on the host by the learner's
    count of critic steps, as ``SACLearner.update`` chooses."""

    @staticmethod
    def passes_of(sac) -> TargetCritics | CrossQCritics:
        """How ``sac``'s critics run: CrossQ's (``algo.crossq``, with its critics' renormalisation constants) or
        with target critics."""
        return CrossQCritics(sac.critic.batch_renorm_settings()) if sac.cfg.crossq else TargetCritics()

    @classmethod
    def fits(cls, sac) -> bool:
        """Fused MLPs over flat encoders (CrossQ's critics: their batch-renormalised modules over a flat encoder),
        each net's optimizer over exactly its weights (alpha's apart)."""
        return cls.passes_of(sac).fits(sac)

    def __init__(self, sac):
        cfg = sac.cfg
        self.sac = sac
        alpha_hyper = adam_constants(sac.alpha_opt) if sac.alpha_opt is not None else None
        critics = sac.critic_kind
        if isinstance(critics, QuantileCritics):  # J_Z's custom op: its compiled backward keeps no [N, B, M, K] pairs
            critics = dataclasses.replace(critics, fused_loss=True)
        self.spec = SACSpec(cfg.activation, critics, cfg.actor_update, sac.actor.fused.weights[-1].shape[0] // 2,
                            sac.actor.log_std_min, sac.actor.log_std_max, cfg.reward_scale, sac.actor.fused.dtype,
                            cfg.tau, sac.alpha_opt is not None,
                            (adam_constants(sac.actor_opt), adam_constants(sac.critic_opt), alpha_hyper),
                            self.passes_of(sac))
        self.step = CompiledStep(partial(sac_step, self.spec), "SAC update", autograd=True)
        self.critic_step = None
        if cfg.policy_delay > 1:
            self.critic_step = CompiledStep(partial(sac_step, dataclasses.replace(self.spec, actor_step=False)),
                                            "SAC critic update", autograd=True)
        self.steps = (self.step,) if self.critic_step is None else (self.step, self.critic_step)
        lr = lambda opt: opt.param_groups[0]["lr"] if opt is not None else 0.0
        self.scheduled = ScheduledInputs(lambda: (lr(sac.actor_opt), lr(sac.critic_opt), lr(sac.alpha_opt),
                                                  sac.target_entropy), sac.log_alpha.device)

    def __call__(self, batch) -> dict[str, torch.Tensor]:
        sac = self.sac
        actor = sac.actor.fused._masters
        # CrossQ: its critics' params and running statistics (in the target's place) and their own encoding of s'
        critic, target, critic_next = self.spec.passes.tensors(sac, batch)
        la = sac.log_alpha
        alpha_state = (la, *([t[0] for t in adam_tensors(sac.alpha_opt, [la])] if sac.alpha_opt is not None else []))
        # (as SACLearner.update draws them: CrossQ a~'s noise and then a''s; SAC's one [2B, A] draw is those
        # numbers wherever B A is a multiple of 16)
        eps = self.spec.passes.noise(batch.action.shape[0], self.spec.n_act, batch.action.device)
        sac.critic_steps += 1
        actor_due = self.critic_step is None or sac.critic_steps % sac.cfg.policy_delay == 0
        with torch.no_grad():
            args = ((actor, *adam_tensors(sac.actor_opt, actor)), (critic, *adam_tensors(sac.critic_opt, critic)),
                    target, alpha_state, sac.actor.encoder(batch.obs), sac.actor.encoder(batch.next_obs),
                    sac.critic.encoder(batch.obs), critic_next, batch.action,
                    batch.reward, batch.discount, eps, self.scheduled())
            metrics = (self.step if actor_due else self.critic_step)(*args)
        # Compiled kernels and torch's fused Adam write the tensors without bumping their version counters, which
        # the fused MLPs' low-precision copies (used by autograd callers such as export) rely on.
        torch.autograd.graph.increment_version(actor + critic + target + [la])
        if self.critic_step is None:
            return metrics
        if actor_due:  # policy_delay: the actor's figures, which the rows show until its next step
            sac._actor_metrics = {k: metrics[k] for k in ("loss_pi", "entropy", "loss_alpha") if k in metrics}
            return metrics
        return {**metrics, **sac._actor_metrics}
