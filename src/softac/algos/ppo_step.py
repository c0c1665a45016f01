"""PPO's minibatch step as a pure function of tensors: one gradient step of Schulman et al. 2017's combined objective
(eq. 9) over ``softac.losses.ppo``, its gradients from autograd, eager or compiled whole (see
``softac.algos.sac_step``):

    L = -L^CLIP + c1 L^VF - c2 H[pi],

then the global gradient norm clipped to ``algo.max_grad_norm`` and one Adam step, as ``PPOLearner._minibatch_step``
takes them through the nets' modules. The policy and the value net run as the fused MLP custom op
(``softac.nets.fused``); the Adam state is torch's own, so checkpoints and a later ``opt.step()`` read what the step
wrote.

It runs where both nets are fused MLPs over flat encoders and the one optimiser is a plain fused Adam over log sigma,
the policy's layers and the value net's layers, in that order (every state-vector task); image encoders take
``PPOLearner._minibatch_step`` through the nets' modules.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import torch

from softac.fast.adam import (
    ScheduledInputs,
    adam_,
    adam_constants,
    adam_tensors,
    is_plain_fused_adam,
)
from softac.fast.compiled import PPO_COMPILE_MIN_UPDATES, CompiledStep
from softac.fast.update import HandWritten
from softac.losses.ppo import (
    clipped_surrogate_loss,
    diagonal_gaussian_entropy,
    diagonal_gaussian_log_prob,
    normalize_advantage,
    ratio_diagnostics,
    value_loss,
)
from softac.nets.encoders import FlatEncoder
from softac.nets.fused import fused_mlp


@dataclass(frozen=True)
class PPOSpec:
    """Everything static about one PPO's minibatch step: Python constants that a compiled step specialises on."""

    activation: str
    tanh_mean: bool
    n_policy: int  # the policy's tensors in the parameter list (its layers' weights and biases)
    dtype: torch.dtype  # the matmul dtype of the fused MLPs
    clip_range: float
    clip_range_vf: float | None
    vf_coef: float
    ent_coef: float
    max_grad_norm: float | None
    normalize_advantage: bool
    adam: tuple  # (beta1, beta2, eps, weight_decay)


def _masters(layers) -> list[torch.Tensor]:
    """``nn.Linear`` parameters in module order (w_1, b_1, w_2, b_2, ...) as a fused MLP takes them: weights, then
    biases."""
    return [*layers[0::2], *layers[1::2]]


def clip_grad_norm(grads, max_norm: float) -> list[torch.Tensor]:
    """The gradients scaled to a global L2 norm of at most ``max_norm``, as ``nn.utils.clip_grad_norm_`` scales
    them."""
    norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
    scale = (max_norm / (norm + 1e-6)).clamp(max=1.0)
    return [g * scale for g in grads]


def ppo_step(spec: PPOSpec, params, exp_avgs, exp_avg_sqs, steps, x_pi, x_v, action, old_log_prob, old_value,
             advantage, returns, lr) -> dict[str, torch.Tensor]:
    """One minibatch step of L = -L^CLIP + c1 L^VF - c2 H[pi], written in place into ``params`` and their Adam state.

    ``params``: the optimiser's list (log sigma, the policy's layers, the value net's layers, each layer's weight
    then bias; fp32, requiring grad), ``exp_avgs`` / ``exp_avg_sqs`` / ``steps`` their Adam state; ``x_pi`` /
    ``x_v``: the minibatch's observations encoded for the policy and the value net; ``old_log_prob`` /
    ``old_value``: log pi_old(a|s) and V_old(s) from the rollout; ``lr``: the learning rate, a 0-dim tensor (an
    input, so that a schedule compiles nothing again). Returns the metrics (tensors, no host sync)."""
    log_std, policy, value_net = params[0], _masters(params[1:1 + spec.n_policy]), _masters(params[1 + spec.n_policy:])
    adv = normalize_advantage(advantage) if spec.normalize_advantage else advantage
    with torch.enable_grad():
        # pi(.|s) = N(mu(s), diag(sigma^2)), sigma state-independent; r = pi(a|s) / pi_old(a|s) inside L^CLIP.
        mean = fused_mlp(spec.activation, x_pi, policy, spec.dtype)
        if spec.tanh_mean:
            mean = torch.tanh(mean)
        log_std_b = log_std.expand_as(mean)
        log_prob = diagonal_gaussian_log_prob(mean, log_std_b, action)
        loss_pi = clipped_surrogate_loss(log_prob, old_log_prob, adv, spec.clip_range)
        entropy = diagonal_gaussian_entropy(log_std_b).mean()
        value = fused_mlp(spec.activation, x_v, value_net, spec.dtype).squeeze(-1)
        loss_v = value_loss(value, returns, old_value, spec.clip_range_vf)
        grads = torch.autograd.grad(loss_pi + spec.vf_coef * loss_v - spec.ent_coef * entropy, params)
    with torch.no_grad():
        if spec.max_grad_norm is not None:
            grads = clip_grad_norm(grads, spec.max_grad_norm)
        adam_(params, grads, exp_avgs, exp_avg_sqs, steps, lr, *spec.adam)
        return {"loss_pi": loss_pi.detach(), "loss_v": loss_v.detach(), "entropy": entropy.detach(),
                **ratio_diagnostics(log_prob.detach() - old_log_prob, spec.clip_range)}


def _linears(net) -> list[torch.nn.Linear]:
    return [m for m in net.net if isinstance(m, torch.nn.Linear)]


def _parameters(ppo) -> list[torch.Tensor]:
    """log sigma, the policy's layers, the value net's layers: the order ``PPOLearner`` gives its optimiser (a
    module's own parameters come before its children's)."""
    layers = lambda net: [t for m in _linears(net) for t in (m.weight, m.bias)]
    return [ppo.actor.policy.log_std, *layers(ppo.actor.policy), *layers(ppo.value)]


class PPOUpdate(HandWritten):
    """``PPOLearner``'s minibatch step through ``ppo_step``, eager or compiled."""

    min_updates = PPO_COMPILE_MIN_UPDATES  # a minibatch step saves less by compiling than SAC's update

    @classmethod
    def fits(cls, ppo) -> bool:
        """Fused MLPs over flat encoders, one plain fused Adam over exactly log sigma, the policy's layers and the
        value net's layers, in that order."""
        nets = (ppo.actor.policy, ppo.value)
        if any(net.fused is None or not isinstance(net.encoder, FlatEncoder) for net in nets):
            return False
        return (len({net.fused.dtype for net in nets}) == 1 and is_plain_fused_adam(ppo.opt)
                and [id(p) for p in ppo.opt.param_groups[0]["params"]] == [id(p) for p in _parameters(ppo)])

    def __init__(self, ppo):
        cfg, policy = ppo.cfg, ppo.actor.policy
        self.ppo = ppo
        self.spec = PPOSpec(cfg.activation, policy.tanh_mean, 2 * len(_linears(policy)), policy.fused.dtype,
                            cfg.clip_range, cfg.clip_range_vf, cfg.vf_coef, cfg.ent_coef, cfg.max_grad_norm,
                            cfg.normalize_advantage, adam_constants(ppo.opt))
        self.params = _parameters(ppo)  # (load_state_dict copies into these tensors: the list stays valid)
        self.step = CompiledStep(partial(ppo_step, self.spec), "PPO minibatch step", autograd=True)
        self.steps = (self.step,)
        self.scheduled = ScheduledInputs(lambda: (ppo.opt.param_groups[0]["lr"],), ppo.device)

    def __call__(self, mb) -> dict[str, torch.Tensor]:
        """One minibatch step on ``mb`` (a ``RolloutBatch``); returns its metrics."""
        ppo, params = self.ppo, self.params
        with torch.no_grad():
            metrics = self.step(params, *adam_tensors(ppo.opt, params), ppo.actor.policy.encoder(mb.obs),
                                ppo.value.encoder(mb.obs), mb.action, mb.old_log_prob, mb.old_value, mb.advantage,
                                mb.returns, self.scheduled()[0])
        # Compiled kernels and torch's fused Adam write the tensors without bumping their version counters, which
        # the fused MLPs' low-precision copies rely on.
        torch.autograd.graph.increment_version(params)
        return metrics
