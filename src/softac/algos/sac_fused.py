"""SAC's whole update with hand-written gradients: no autograd graph at all.

Why: on a CPU the update of 256x256 nets is dominated by per-op overhead, and after the fused MLP
kernels (``softac.nets.fused``) much of what is left is autograd's own bookkeeping: the nodes of the
sampling, log-prob and loss arithmetic, the engine, the custom functions' Python. Here the forward
values come from the same pure functions as the reference update (``softac.losses.sac``) and the
gradients of J_Q, J_pi and J(alpha) are written out below; ``tests/test_fast_path.py`` checks them
against autograd on the reference path.

It runs where both nets are fused MLPs over plain concatenated leaves (every state-vector task);
image encoders keep the autograd update.

Gradients (``B`` rows, ``N`` critics, a = tanh(u), u = mu + sigma eps, alpha detached):
    dJ_Q / dQ_i(s, a)       = (Q_i - y) / B
    dJ_pi / dQ_i(s, a~)     = -(d agg / dQ_i) / B           (agg: min, mean or median)
    dJ_pi / dlog pi         = alpha / B
    dlog pi / dmu           = 2 a                            (the Gaussian term's total derivative is 0)
    dlog pi / dlog sigma    = -1 + 2 a sigma eps
    da / du                 = 1 - a^2,   du / dmu = 1,   du / dlog sigma = sigma eps
    dJ(alpha) / dlog alpha  = -mean(log pi + H_bar)
"""

from __future__ import annotations

import torch

from softac.algos.common import optimizer_step
from softac.losses.sac import actor_loss, aggregate, alpha_loss, critic_loss, polyak_, soft_target, \
    squashed_gaussian_log_prob
from softac.nets.fused import mlp_backward, mlp_forward


def aggregate_weights(q: torch.Tensor, how: str) -> torch.Tensor:
    """d agg(q) / dq for ``q: [N, B]`` (what autograd gives: min's and median's picks are one-hot)."""
    n = q.shape[0]
    if how == "mean":
        return torch.full_like(q, 1.0 / n)
    if how == "min":
        return torch.zeros_like(q).scatter_(0, q.argmin(0, keepdim=True), 1.0)
    if how == "median":
        order = q.argsort(0)
        w = torch.zeros_like(q)
        if n % 2:
            return w.scatter_(0, order[n // 2:n // 2 + 1], 1.0)
        return w.scatter_(0, order[n // 2 - 1:n // 2 + 1], 0.5)
    raise ValueError(f"unknown aggregation {how!r}")


def can_fuse(sac) -> bool:
    """Whether ``sac``'s nets fit the hand-written update (fused MLPs over flat encoders, disjoint optimizers)."""
    from softac.nets import FlatEncoder

    actor, critic = sac.actor, sac.critic
    if actor.fused is None or critic.fused is None:
        return False
    if not (isinstance(actor.encoder, FlatEncoder) and isinstance(critic.encoder, FlatEncoder)):
        return False
    ids = lambda ps: {id(p) for p in ps}
    groups = [(sac.actor_opt, actor.fused._masters), (sac.critic_opt, critic.fused._masters)]
    return all(ids(p for g in o.param_groups for p in g["params"]) == ids(m) for o, m in groups)


def _critic_step(sac, grads: list[torch.Tensor]) -> None:
    for p, g in zip(sac.critic.fused._masters, grads):
        p.grad = g
    optimizer_step(sac.critic_opt)


@torch.no_grad()
def fused_update(sac, batch) -> dict[str, torch.Tensor]:
    """The same step as ``SAC.update`` (``algo.actor_update`` decides whether the actor's loss reads the
    critics before or after their step), with the gradients computed by hand."""
    cfg, actor, critic = sac.cfg, sac.actor, sac.critic
    alpha = sac.log_alpha.detach().exp()
    b = batch.action.shape[0]
    n_act = batch.action.shape[-1]

    # pi(.|s) and pi(.|s') in one pass of the actor (rows :B are s and train the actor).
    fa = actor.fused
    wa = fa._compute_tensors()
    n_layers = len(fa.weights)
    x = torch.cat([actor.encoder(batch.obs), actor.encoder(batch.next_obs)])
    out, saved_a = mlp_forward(fa.activation, x, wa[:n_layers], wa[n_layers:])
    mean, raw_log_std = out[:, :n_act], out[:, n_act:]
    log_std = raw_log_std.clamp(actor.log_std_min, actor.log_std_max)
    std = log_std.exp()
    eps = torch.randn_like(mean)
    u = mean + std * eps
    a = torch.tanh(u)
    log_prob_all = squashed_gaussian_log_prob(mean, log_std, u)
    log_prob, next_log_prob = log_prob_all[:b], log_prob_all[b:]

    # y = r + gamma (1 - d)(agg_i Q_targ,i(s', a') - alpha log pi(a'|s'))
    ft = sac.critic_target.fused
    wt = ft._compute_tensors()
    xt = torch.cat([sac.critic_target.encoder(batch.next_obs), a[b:]], -1)
    next_q = aggregate(mlp_forward(ft.activation, xt, wt[:len(ft.weights)], wt[len(ft.weights):])[0].squeeze(-1),
                       cfg.aggregation)
    y = soft_target(cfg.reward_scale * batch.reward, batch.discount, next_q, next_log_prob, alpha)

    fc = critic.fused
    n_c = len(fc.weights)
    feats = critic.encoder(batch.obs)
    x_q, x_pi = torch.cat([feats, batch.action], -1), torch.cat([feats, a[:b]], -1)
    metrics: dict[str, torch.Tensor] = {}
    if cfg.actor_update == "simultaneous":
        # Q(s, a) and Q(s, a~) in one pass of the critic ensemble (rows :B train the critics).
        wc = fc._compute_tensors()
        q_both, saved_c = mlp_forward(fc.activation, torch.cat([x_q, x_pi]), wc[:n_c], wc[n_c:])
        q_both = q_both.squeeze(-1)
        q, q_pi = q_both[:, :b], q_both[:, b:]
        grad_q = torch.cat([(q - y) / b, aggregate_weights(q_pi, cfg.aggregation) / -b], 1).unsqueeze(-1)
        dxc, dwc, dbc = mlp_backward(fc.activation, saved_c, wc[:n_c], grad_q, rows=b, need_x=True)
        _critic_step(sac, dwc + dbc)
        grad_action = dxc[b:, -n_act:]
    else:
        # The critics' step first, then Q(s, a~) on the stepped critics (their bf16 copies refreshed).
        wc = fc._compute_tensors()
        q, saved_c = mlp_forward(fc.activation, x_q, wc[:n_c], wc[n_c:])
        q = q.squeeze(-1)
        _, dwc, dbc = mlp_backward(fc.activation, saved_c, wc[:n_c], ((q - y) / b).unsqueeze(-1))
        _critic_step(sac, dwc + dbc)
        wc = fc._compute_tensors()
        q_pi, saved_pi = mlp_forward(fc.activation, x_pi, wc[:n_c], wc[n_c:])
        q_pi = q_pi.squeeze(-1)
        grad_pi = (aggregate_weights(q_pi, cfg.aggregation) / -b).unsqueeze(-1)
        dxc, _, _ = mlp_backward(fc.activation, saved_pi, wc[:n_c], grad_pi, need_x=True, need_w=False)
        grad_action = dxc[:, -n_act:]
    loss_q = critic_loss(q, y)
    loss_pi = actor_loss(log_prob, aggregate(q_pi, cfg.aggregation), alpha)

    # Actor backward, rows :B: through tanh, the reparameterisation, the log-prob and the clamp.
    a_cur, std_eps = a[:b], std[:b] * eps[:b]
    dlog_prob = alpha / b
    grad_u = grad_action * (1.0 - a_cur * a_cur) + (2.0 * dlog_prob) * a_cur
    grad_log_std = grad_u * std_eps - dlog_prob
    raw = raw_log_std[:b]
    grad_log_std = grad_log_std * ((raw >= actor.log_std_min) & (raw <= actor.log_std_max))
    _, dwa, dba = mlp_backward(fa.activation, saved_a, wa[:n_layers], torch.cat([grad_u, grad_log_std], -1),
                               rows=b)

    metrics.update(loss_q=loss_q, loss_pi=loss_pi, alpha=alpha, q=q.mean(), entropy=-log_prob.mean())
    for p, g in zip(fa._masters, dwa + dba):
        p.grad = g
    optimizer_step(sac.actor_opt)
    if sac.alpha_opt is not None:
        metrics["loss_alpha"] = alpha_loss(sac.log_alpha, log_prob, sac.target_entropy)
        sac.log_alpha.grad = -(log_prob + sac.target_entropy).mean()
        optimizer_step(sac.alpha_opt)
    polyak_(sac._target, sac._online, cfg.tau)
    return metrics
