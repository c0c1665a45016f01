"""TQC's whole update with hand-written gradients: no autograd graph at all. It is kept for TQC alone, where it is
still > 3 % faster than the single-source step (``softac.algos.sac_step``) at 2 threads (BENCHMARKS.md: the gate);
SAC's expected critics passed their gate and run the single-source step only, so their hand-written gradients
(min / mean / median aggregation) are gone.

Why: on a CPU the update of 256x256 nets is dominated by per-op overhead, and after the fused MLP
kernels (``softac.fast.mlp``) much of what is left is autograd's own bookkeeping: the nodes of the
sampling, log-prob and loss arithmetic, the engine, the custom functions' Python. Here the forward
values come from the same pure functions as the reference update (``softac.losses.sac``) and the
gradients of J_Z, J_pi and J(alpha) are written out below; ``tests/test_tqc.py`` checks them
against autograd on the reference path.

It runs where both nets are fused MLPs over plain concatenated leaves (every state-vector task) and the critics
are TQC's quantile critics; image encoders keep the autograd update.

Gradients (``B`` rows, ``N`` critics, a = tanh(u), u = mu + sigma eps, alpha detached):
    dJ_pi / dlog pi         = alpha / B
    dlog pi / dmu           = 2 a                            (the Gaussian term's total derivative is 0)
    dlog pi / dlog sigma    = -1 + 2 a sigma eps
    da / du                 = 1 - a^2,   du / dmu = 1,   du / dlog sigma = sigma eps
    dJ(alpha) / dlog alpha  = -mean(log pi + H_bar)
TQC's quantile critics (``M`` quantiles a critic, ``K`` target atoms, u = y_k - theta):
    dJ_Z / dtheta_n^m(s, a)   = -sum_k |tau_m - 1{u < 0}| clamp(u, -1, 1) / (B M K)
    dJ_pi / dtheta_n^m(s, a~) = -1 / (B N M)                 (the actor reads the mean of all quantiles)
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import torch

from softac.fast.adam import ScheduledInputs, adam_, adam_constants, adam_tensors
from softac.fast.compiled import CompiledStep
from softac.fast.mlp import mlp_backward, mlp_forward
from softac.fast.update import HandWritten, fused_nets_fit
from softac.losses.sac import actor_loss, alpha_loss, polyak_, squashed_gaussian_log_prob
from softac.losses.tqc import mean_quantile, quantile_critic_loss_and_grad, truncated_quantile_target


def _policy_grad(q_pi: torch.Tensor) -> torch.Tensor:
    """dJ_pi / dtheta(s, a~) through the critics' ``[N, B, M]`` quantiles: the actor reads their mean."""
    return torch.full_like(q_pi, -1.0 / q_pi.numel())


@dataclass(frozen=True)
class SACSpec:
    """Everything static about one SAC's update: Python constants that a compiled step specialises on."""

    activation: str
    actor_update: str
    n_act: int
    log_std_min: float
    log_std_max: float
    reward_scale: float
    dtype: torch.dtype  # the matmul dtype of the fused MLPs
    tau: float
    learn_alpha: bool
    adam: tuple  # (beta1, beta2, eps, weight_decay) of the actor's, the critics' and alpha's optimizers
    drop_quantiles: int  # TQC's quantiles dropped per critic from the target


def sac_step(spec: SACSpec, actor, critic, target, alpha_state, x_actor, x_actor_next, x_critic, x_target_next,
             action, reward, discount, eps, scheduled) -> dict[str, torch.Tensor]:
    """One TQC update as a pure function of tensors, written in place into them.

    ``actor`` / ``critic``: ``(masters, exp_avgs, exp_avg_sqs, steps)``, masters being the fused MLP's weights
    then biases (fp32); ``target``: the target critics' masters; ``alpha_state``: ``(log_alpha, exp_avg,
    exp_avg_sq, step)``; ``x_*``: encoded observations; ``eps``: the reparameterisation noise of pi(.|s) and
    pi(.|s'), ``[2B, A]``; ``scheduled``: 0-dim tensors of the actor's, the critics' and alpha's learning rates and
    the target entropy, inputs rather than constants, so that schedules compile nothing again. Returns the metrics
    (tensors, no host sync)."""
    b, n_act = action.shape[0], spec.n_act
    cast = (lambda ts: ts) if spec.dtype == torch.float32 else (lambda ts: [t.to(spec.dtype) for t in ts])
    log_alpha = alpha_state[0]
    alpha = log_alpha.exp()
    lr_a, lr_c, lr_alpha = [(lr, *(constants or ())) for lr, constants in zip(scheduled[:3], spec.adam)]
    target_entropy = scheduled[3]

    # pi(.|s) and pi(.|s') in one pass of the actor (rows :B are s and train the actor).
    n_a = len(actor[0]) // 2
    wa = cast(actor[0])
    out, saved_a = mlp_forward(spec.activation, torch.cat([x_actor, x_actor_next]), wa[:n_a], wa[n_a:])
    mean, raw_log_std = out[:, :n_act], out[:, n_act:]
    log_std = raw_log_std.clamp(spec.log_std_min, spec.log_std_max)
    std = log_std.exp()
    u = mean + std * eps
    a = torch.tanh(u)
    log_prob_all = squashed_gaussian_log_prob(mean, log_std, u)
    log_prob, next_log_prob = log_prob_all[:b], log_prob_all[b:]

    # y: the truncated atoms r + gamma (1 - d)(z_(i)(s', a') - alpha log pi(a'|s'))
    n_c, n = len(critic[0]) // 2, critic[0][0].shape[0]
    target_of = lambda q_next: truncated_quantile_target(spec.reward_scale * reward, discount, q_next, next_log_prob,
                                                         alpha, spec.drop_quantiles)
    x_q, x_pi = torch.cat([x_critic, action], -1), torch.cat([x_critic, a[:b]], -1)
    x_next = torch.cat([x_target_next, a[b:]], -1)
    if spec.actor_update == "simultaneous":
        wt = cast(target)
        y = target_of(mlp_forward(spec.activation, x_next, wt[:n_c], wt[n_c:])[0])
        # Q(s, a) and Q(s, a~) in one pass of the critic ensemble (rows :B train the critics).
        wc = cast(critic[0])
        q_both, saved_c = mlp_forward(spec.activation, torch.cat([x_q, x_pi]), wc[:n_c], wc[n_c:])
        q, q_pi = q_both[:, :b], q_both[:, b:]
        loss_q, grad_critic = quantile_critic_loss_and_grad(q, y)
        grad_q = torch.cat([grad_critic, _policy_grad(q_pi)], 1)
        dxc, dwc, dbc = mlp_backward(spec.activation, saved_c, wc[:n_c], grad_q, rows=b, need_x=True)
        adam_(critic[0], dwc + dbc, *critic[1:], *lr_c)
        grad_action = dxc[b:, -n_act:]
    else:
        # Q_i(s, a) and Q_targ,i(s', a') in one pass of a 2N-member ensemble (the N critics, then their targets):
        # one matmul per layer instead of two; only the first N members are differentiated.
        w_both = [torch.cat([o, t]) for o, t in zip(cast(critic[0]), cast(target))]
        x_both = torch.cat([x_q.expand(n, *x_q.shape), x_next.expand(n, *x_next.shape)])
        out, saved = mlp_forward(spec.activation, x_both, w_both[:n_c], w_both[n_c:])
        q, y = out[:n], target_of(out[n:])
        loss_q, grad_critic = quantile_critic_loss_and_grad(q, y)
        _, dwc, dbc = mlp_backward(spec.activation, [t[:n] for t in saved], [w[:n] for w in w_both[:n_c]],
                                   grad_critic)
        adam_(critic[0], dwc + dbc, *critic[1:], *lr_c)
        # Then Q(s, a~) on the stepped critics.
        wc = cast(critic[0])
        q_pi, saved_pi = mlp_forward(spec.activation, x_pi, wc[:n_c], wc[n_c:])
        dxc, _, _ = mlp_backward(spec.activation, saved_pi, wc[:n_c], _policy_grad(q_pi), need_x=True,
                                 need_w=False)
        grad_action = dxc[:, -n_act:]
    metrics = {"loss_q": loss_q, "loss_pi": actor_loss(log_prob, mean_quantile(q_pi), alpha),
               "alpha": alpha, "q": q.mean(), "entropy": -log_prob.mean()}

    # Actor backward, rows :B: through tanh, the reparameterisation, the log-prob and the clamp.
    a_cur, std_eps = a[:b], std[:b] * eps[:b]
    dlog_prob = alpha / b
    grad_u = grad_action * (1.0 - a_cur * a_cur) + (2.0 * dlog_prob) * a_cur
    grad_log_std = grad_u * std_eps - dlog_prob
    raw = raw_log_std[:b]
    grad_log_std = grad_log_std * ((raw >= spec.log_std_min) & (raw <= spec.log_std_max))
    _, dwa, dba = mlp_backward(spec.activation, saved_a, wa[:n_a], torch.cat([grad_u, grad_log_std], -1), rows=b)
    adam_(actor[0], dwa + dba, *actor[1:], *lr_a)
    if spec.learn_alpha:
        metrics["loss_alpha"] = alpha_loss(log_alpha, log_prob, target_entropy)
        adam_([log_alpha], [-(log_prob + target_entropy).mean()], *([t] for t in alpha_state[1:]), *lr_alpha)
    polyak_(target, critic[0], spec.tau)
    return metrics


class HandWrittenSACUpdate(HandWritten):
    """TQC's ``sac.update`` through ``sac_step``, eager or compiled (``compile()``: torch.compile with Inductor, which
    turns the ~200 small ops around the matmuls into a few C++ kernels; ~1.5x faster here, docs/notes/benchmarks-log-2026-12.md)."""

    @classmethod
    def fits(cls, sac) -> bool:
        """TQC's quantile critics (and no CrossQ), fused MLPs over flat encoders, each net's optimizer over exactly
        its weights (alpha's apart); an actor step at every critic step (``algo.policy_delay`` 1)."""
        cfg = sac.cfg
        nets = [(sac.actor, sac.actor_opt), (sac.critic, sac.critic_opt)]
        return (cfg.critic == "quantile" and not cfg.crossq and cfg.policy_delay == 1
                and fused_nets_fit(nets, [sac.alpha_opt] if sac.alpha_opt is not None else []))

    def __init__(self, sac):
        cfg = sac.cfg
        self.sac = sac
        alpha_hyper = adam_constants(sac.alpha_opt) if sac.alpha_opt is not None else None
        self.spec = SACSpec(cfg.activation, cfg.actor_update, sac.actor.fused.weights[-1].shape[0] // 2,
                             sac.actor.log_std_min, sac.actor.log_std_max, cfg.reward_scale, sac.actor.fused.dtype,
                             cfg.tau, sac.alpha_opt is not None,
                             (adam_constants(sac.actor_opt), adam_constants(sac.critic_opt), alpha_hyper),
                             cfg.top_quantiles_to_drop)
        self.step = CompiledStep(partial(sac_step, self.spec), "SAC update")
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
        args = ((actor, *adam_tensors(sac.actor_opt, actor)), (critic, *adam_tensors(sac.critic_opt, critic)),
                target, alpha_state, sac.actor.encoder(batch.obs), sac.actor.encoder(batch.next_obs),
                sac.critic.encoder(batch.obs), sac.critic_target.encoder(batch.next_obs), batch.action,
                batch.reward, batch.discount, eps, self.scheduled())
        with torch.no_grad():
            metrics = self.step(*args)
        # Compiled kernels write the tensors without bumping their version counters, which the fused MLPs'
        # low-precision copies (used by autograd callers such as export) rely on.
        torch.autograd.graph.increment_version(actor + critic + target + [la])
        return metrics
