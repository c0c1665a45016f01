"""TD3's (and DDPG's) update with hand-written gradients, as pure functions of tensors (see ``softac.fast.sac``).

Why: as for SAC, the update of small MLPs on a CPU is mostly per-op overhead; written out, and compiled
(``algo.compile``), the ops around the matmuls become a few C++ kernels. The forward values come from the
same functions as the reference update (``softac.losses.td3``, ``softac.losses.sac``);
``tests/test_td3.py`` checks both steps against autograd on the reference path.

Gradients (``B`` rows, ``N`` critics, a = tanh(f(s))):
    dJ_Q / dQ_i(s, a)     = (Q_i - y) / B
    dJ_mu / dQ_1(s, mu(s)) = -1 / B                 (the actor ascends the first critic only)
    dmu / df              = 1 - mu^2
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import torch

from softac.fast.adam import ScheduledInputs, adam_, adam_constants, adam_tensors
from softac.fast.compiled import CompiledStep
from softac.fast.mlp import mlp_backward, mlp_forward
from softac.fast.update import HandWritten, fused_nets_fit
from softac.losses.sac import aggregate, critic_loss, polyak_
from softac.losses.td3 import clipped_double_q_target, deterministic_policy_loss, target_policy_smoothing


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


def _cast(spec: TD3Spec, ts):
    return ts if spec.dtype == torch.float32 else [t.to(spec.dtype) for t in ts]


def td3_critic_step(spec: TD3Spec, critic, critic_target, actor_target, x_actor_next, x_critic, x_target_next,
                    action, reward, discount, noise, lr) -> dict[str, torch.Tensor]:
    """The critics' step toward y = r + gamma (1 - d) agg_i Q_targ,i(s', clip(mu_targ(s') + clip(eps))).

    ``critic``: ``(masters, exp_avgs, exp_avg_sqs, steps)``; ``critic_target`` / ``actor_target``: masters
    (weights then biases, fp32); ``noise``: N(0, 1) draws ``[B, A]`` for the smoothing (None without it); ``lr``: the
    critics' learning rate, a 0-dim tensor (an input, so that a schedule compiles nothing again)."""
    b = action.shape[0]
    wat = _cast(spec, actor_target)
    n_a = len(wat) // 2
    next_action = torch.tanh(mlp_forward(spec.activation, x_actor_next, wat[:n_a], wat[n_a:])[0])
    if spec.target_noise > 0:
        next_action = target_policy_smoothing(next_action, spec.target_noise * noise, spec.target_noise_clip)
    # Q_i(s, a) and Q_targ,i(s', a~) in one pass of a 2N-member ensemble (the N critics, then their targets);
    # only the first N members are differentiated.
    n_c, n = len(critic[0]) // 2, critic[0][0].shape[0]
    w_both = [torch.cat([o, t]) for o, t in zip(_cast(spec, critic[0]), _cast(spec, critic_target))]
    x_q, x_next = torch.cat([x_critic, action], -1), torch.cat([x_target_next, next_action], -1)
    x_both = torch.cat([x_q.expand(n, *x_q.shape), x_next.expand(n, *x_next.shape)])
    out, saved = mlp_forward(spec.activation, x_both, w_both[:n_c], w_both[n_c:])
    out = out.squeeze(-1)
    q = out[:n]
    y = clipped_double_q_target(reward, discount, aggregate(out[n:], spec.aggregation))
    _, dwc, dbc = mlp_backward(spec.activation, [t[:n] for t in saved], [w[:n] for w in w_both[:n_c]],
                               ((q - y) / b).unsqueeze(-1))
    adam_(critic[0], dwc + dbc, *critic[1:], lr, *spec.adam[1])
    return {"loss_q": critic_loss(q, y), "q": q.mean()}


def td3_actor_step(spec: TD3Spec, actor, critic, actor_target, critic_target, x_actor, x_critic, lr) -> torch.Tensor:
    """The actor's step up Q_1(s, mu(s)) (the stepped critics, frozen), then the Polyak step of both targets.

    ``actor``: ``(masters, exp_avgs, exp_avg_sqs, steps)``; ``critic`` and the targets: masters; ``lr``: the actor's
    learning rate (a 0-dim tensor). Returns J_mu."""
    b = x_actor.shape[0]
    wa = _cast(spec, actor[0])
    n_a = len(wa) // 2
    out, saved_a = mlp_forward(spec.activation, x_actor, wa[:n_a], wa[n_a:])
    mu = torch.tanh(out)
    w1 = [w[:1] for w in _cast(spec, critic)]  # the first critic
    n_c = len(w1) // 2
    q_pi, saved_pi = mlp_forward(spec.activation, torch.cat([x_critic, mu], -1), w1[:n_c], w1[n_c:])
    loss_pi = deterministic_policy_loss(q_pi[0, :, 0])
    grad_q = torch.full_like(q_pi, -1.0 / b)
    dxc, _, _ = mlp_backward(spec.activation, saved_pi, w1[:n_c], grad_q, need_x=True, need_w=False)
    grad_f = dxc[:, -spec.n_act:] * (1.0 - mu * mu)
    _, dwa, dba = mlp_backward(spec.activation, saved_a, wa[:n_a], grad_f)
    adam_(actor[0], dwa + dba, *actor[1:], lr, *spec.adam[0])
    polyak_([*actor_target, *critic_target], [*actor[0], *critic], spec.tau)
    return loss_pi


class HandWrittenTD3Update(HandWritten):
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
        self._critic_step = CompiledStep(partial(td3_critic_step, self.spec), f"{name} critic step")
        self._actor_step = CompiledStep(partial(td3_actor_step, self.spec), f"{name} actor step")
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
        # The smoothing noise is drawn where the reference update draws it, so both take the same numbers.
        noise = torch.randn_like(batch.action) if self.spec.target_noise > 0 else None
        with torch.no_grad():
            metrics = self._critic_step((critic, *adam_tensors(td3.critic_opt, critic)),
                                        td3.critic_target.fused._masters, td3.actor_target.fused._masters,
                                        td3.actor_target.encoder(batch.next_obs), td3.critic.encoder(batch.obs),
                                        td3.critic_target.encoder(batch.next_obs), batch.action, batch.reward,
                                        batch.discount, noise, self.scheduled()[1])
        # (compiled kernels do not bump version counters, which the fused MLPs' low-precision copies read)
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
