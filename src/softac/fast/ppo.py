"""PPO's minibatch step with hand-written gradients, as one pure function of tensors (see ``softac.fast.sac``).

Why: a minibatch of 64 rows through two [64, 64] MLPs is a few microseconds of arithmetic and ~1 ms of
autograd and per-op overhead; written out, and compiled (``algo.compile``), it is a few C++ kernels.
The forward values come from ``softac.losses.ppo``; ``tests/test_ppo.py`` checks the step against autograd.

Gradients (``B`` rows; a the stored action, z = (a - mu) / sigma, rho = pi / pi_old, A^ the advantage):
    dL / drho_i        = -(A^_i / B) * (w_i + (1 - w_i) * [1 - eps <= rho_i <= 1 + eps])
                         w_i = 1, 1/2, 0 as rho A^ is <, =, > clip(rho) A^   (min's choice; autograd splits ties)
    dlog pi / dmu      = z / sigma,     dlog pi / dlog sigma = z^2 - 1,     dH / dlog sigma = 1 per row
    dL^VF / dV_i       = (1 / B) (V_i - R_i), or with clipping max's choice between it and the clipped term
then the global gradient norm is clipped to ``max_grad_norm`` and Adam steps, as ``gradient_step`` does.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import torch

from softac.fast.adam import ScheduledInputs, adam_, adam_constants, adam_tensors, is_plain_fused_adam
from softac.fast.compiled import CompiledStep
from softac.fast.mlp import mlp_backward, mlp_forward
from softac.fast.update import HandWritten
from softac.losses.ppo import (clipped_surrogate_loss, diagonal_gaussian_entropy, diagonal_gaussian_log_prob,
                               normalize_advantage, ratio_diagnostics, value_loss)
from softac.nets import FlatEncoder

# A compiled minibatch step saves ~0.3 ms (of ~1 ms) here, so ``auto`` compiles runs of at least this many
# minibatch steps (~330k env steps with SB3's defaults), which pay back a ~15 s compile.
PPO_COMPILE_MIN_UPDATES = 50_000


@dataclass(frozen=True)
class PPOSpec:
    """Everything static about one PPO's minibatch step."""

    activation: str
    tanh_mean: bool
    n_layers: int  # of each MLP
    clip_range: float
    clip_range_vf: float | None
    vf_coef: float
    ent_coef: float
    max_grad_norm: float | None
    normalize_advantage: bool
    adam: tuple  # (beta1, beta2, eps, weight_decay)


def _choice(first: torch.Tensor, second: torch.Tensor, take_first) -> torch.Tensor:
    """Autograd's share of the gradient for ``first`` in min/max(first, second): 1, 1/2 on ties, else 0."""
    return torch.where(first == second, 0.5, take_first(first, second).to(first.dtype))


def ppo_step(spec: PPOSpec, params, exp_avgs, exp_avg_sqs, steps, x_pi, x_v, action, old_log_prob, old_value,
             advantage, returns, lr) -> dict[str, torch.Tensor]:
    """One minibatch step of L = -L^CLIP + c1 L^VF - c2 H[pi] on ``params`` (the optimizer's order: log sigma, the
    policy's weights and biases layer by layer, then the value net's), written in place with their Adam state; ``lr``:
    the learning rate, a 0-dim tensor (an input, so that a schedule compiles nothing again)."""
    b, n = action.shape[0], spec.n_layers
    log_std, pi_w, pi_b = params[0], params[1:2 * n + 1:2], params[2:2 * n + 1:2]
    v_w, v_b = params[2 * n + 1::2], params[2 * n + 2::2]

    out, saved_pi = mlp_forward(spec.activation, x_pi, pi_w, pi_b)
    mean = torch.tanh(out) if spec.tanh_mean else out
    log_std_b = log_std.expand_as(mean)
    log_prob = diagonal_gaussian_log_prob(mean, log_std_b, action)
    adv = normalize_advantage(advantage) if spec.normalize_advantage else advantage
    loss_pi = clipped_surrogate_loss(log_prob, old_log_prob, adv, spec.clip_range)
    entropy = diagonal_gaussian_entropy(log_std_b).mean()
    value, saved_v = mlp_forward(spec.activation, x_v, v_w, v_b)
    value = value.squeeze(-1)
    loss_v = value_loss(value, returns, old_value, spec.clip_range_vf)

    # Policy: through the ratio, the log-prob, the mean's tanh; log sigma also through the entropy bonus.
    ratio = torch.exp(log_prob - old_log_prob)
    lo, hi = 1.0 - spec.clip_range, 1.0 + spec.clip_range
    w = _choice(ratio * adv, ratio.clamp(lo, hi) * adv, torch.lt)
    inside = ((ratio >= lo) & (ratio <= hi)).to(ratio.dtype)
    grad_log_prob = (-(adv / b) * (w + (1.0 - w) * inside) * ratio).unsqueeze(-1)  # [B, 1]
    z = (action - mean) * torch.exp(-log_std_b)
    grad_mean = grad_log_prob * z * torch.exp(-log_std_b)
    grad_out = grad_mean * (1.0 - mean * mean) if spec.tanh_mean else grad_mean
    grad_log_std = (grad_log_prob * (z * z - 1.0)).sum(0) - spec.ent_coef
    _, dw_pi, db_pi = mlp_backward(spec.activation, saved_pi, pi_w, grad_out)

    # Value: 1/2 mean of the squared error (or of max(unclipped, clipped) with value clipping), times c1.
    grad_v = value - returns
    if spec.clip_range_vf is not None:
        c = spec.clip_range_vf
        clipped = old_value + (value - old_value).clamp(-c, c)
        wv = _choice((value - returns).pow(2), (clipped - returns).pow(2), torch.gt)
        inside_v = ((value - old_value >= -c) & (value - old_value <= c)).to(value.dtype)
        grad_v = wv * grad_v + (1.0 - wv) * (clipped - returns) * inside_v
    _, dw_v, db_v = mlp_backward(spec.activation, saved_v, v_w, (spec.vf_coef / b * grad_v).unsqueeze(-1))

    grads = [grad_log_std] + [g for pair in zip(dw_pi, db_pi) for g in pair] + \
        [g for pair in zip(dw_v, db_v) for g in pair]
    if spec.max_grad_norm is not None:  # as nn.utils.clip_grad_norm_
        norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
        scale = (spec.max_grad_norm / (norm + 1e-6)).clamp(max=1.0)
        grads = [g * scale for g in grads]
    adam_(params, grads, exp_avgs, exp_avg_sqs, steps, lr, *spec.adam)
    return {"loss_pi": loss_pi, "loss_v": loss_v, "entropy": entropy,
            **ratio_diagnostics(log_prob - old_log_prob, spec.clip_range)}


def _linears(net) -> list:
    return [m for m in net.net if isinstance(m, torch.nn.Linear)]


def _ordered(ppo) -> list[torch.Tensor]:
    policy, value = ppo.actor.policy, ppo.value
    layers = lambda net: [t for m in _linears(net) for t in (m.weight, m.bias)]
    return [policy.log_std, *layers(policy), *layers(value)]  # (a module's own parameters come first)


class HandWrittenPPOUpdate(HandWritten):
    """PPO's minibatch step through ``ppo_step``, eager or compiled."""

    min_updates = PPO_COMPILE_MIN_UPDATES

    @classmethod
    def fits(cls, ppo) -> bool:
        """fp32 fused MLPs over flat leaves, one plain fused Adam over exactly log sigma, the policy's layers and
        the value net's layers, in that order."""
        policy, value = ppo.actor.policy, ppo.value
        if any(net.fused is None or net.fused.dtype != torch.float32 or not isinstance(net.encoder, FlatEncoder)
               for net in (policy, value)):
            return False
        if len(_linears(policy)) != len(_linears(value)) or not is_plain_fused_adam(ppo.opt):
            return False
        return [id(p) for p in ppo.opt.param_groups[0]["params"]] == [id(p) for p in _ordered(ppo)]

    def __init__(self, ppo):
        cfg = ppo.cfg
        self.ppo = ppo
        self.spec = PPOSpec(cfg.activation, ppo.actor.policy.tanh_mean, len(_linears(ppo.value)), cfg.clip_range,
                            cfg.clip_range_vf, cfg.vf_coef, cfg.ent_coef, cfg.max_grad_norm, cfg.normalize_advantage,
                            adam_constants(ppo.opt))
        self.params = _ordered(ppo)  # (load_state_dict copies into these tensors: the list stays valid)
        self.step = CompiledStep(partial(ppo_step, self.spec), "PPO minibatch step")
        self.steps = (self.step,)
        self.scheduled = ScheduledInputs(lambda: (ppo.opt.param_groups[0]["lr"],), ppo.device)

    def __call__(self, mb) -> dict[str, torch.Tensor]:
        ppo, params = self.ppo, self.params
        with torch.no_grad():
            metrics = self.step(params, *adam_tensors(ppo.opt, params), ppo.actor.policy.encoder(mb.obs),
                                ppo.value.encoder(mb.obs), mb.action, mb.old_log_prob, mb.old_value, mb.advantage,
                                mb.returns, self.scheduled()[0])
        torch.autograd.graph.increment_version(params)  # (compiled kernels do not bump version counters)
        return metrics
