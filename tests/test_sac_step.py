"""The single-source SAC step (``softac.algos.sac_step``) on a hand-made example: nets with no hidden layer, zero
weights and chosen biases, so that every number of one update can be recomputed from the paper's equations.

With zero weights, Q_i(s, a) is the bias b_i and pi(.|s) is N(mu, sigma^2) with mu and log sigma the actor's two
biases. Adam's first step moves each parameter by -lr sign(g) (m_hat = g, v_hat = g^2), so the step's gradients
show as signs, and where a sign is not obvious it is taken from central differences of the loss written out here.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from softac.algos.sac import SACLearner
from softac.algos.sac_step import SACUpdate
from softac.buffers.replay import Batch
from softac.config import SACConfig

SPACE = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)})
LR, TAU, ALPHA = 1e-3, 0.1, 0.5
MU, LOG_STD = 0.2, -0.5  # the actor's biases
Q, Q_TARG = (1.0, 2.0), (0.5, 1.5)  # the critics' and the target critics' biases
OBS = torch.tensor([[0.0], [0.0]])  # zero observations: no weight of the obs feature gets a gradient
ACTION, REWARD, DISCOUNT = torch.tensor([[0.5], [-0.25]]), torch.tensor([1.0, -1.0]), torch.tensor([0.9, 0.0])


def _sac(**kw) -> SACLearner:
    cfg = SACConfig(**{**dict(hidden_sizes=(), n_critics=2, batch_size=2, precision="fp32-fused", lr_actor=LR,
                              lr_critic=LR, lr_alpha=LR, tau=TAU, alpha=ALPHA, learn_alpha=True, compile="off"), **kw})
    sac = SACLearner(cfg, SPACE, 1)
    assert isinstance(sac._step, SACUpdate)
    with torch.no_grad():
        for net, biases in ((sac.critic, Q), (sac.critic_target, Q_TARG)):
            (layer,) = [m for m in net.net]
            layer.weight.zero_()
            layer.bias.copy_(torch.tensor(biases).view(2, 1, 1))
        sac.actor.head.weight.zero_()
        sac.actor.head.bias.copy_(torch.tensor([MU, LOG_STD]))
    return sac


def _log_prob(u: torch.Tensor) -> torch.Tensor:
    """log pi(tanh(u)|s) for u ~ N(MU, sigma^2), one action dim (eq. 26 written out)."""
    std = math.exp(LOG_STD)
    return (-0.5 * ((u - MU) / std) ** 2 - LOG_STD - 0.5 * math.log(2 * math.pi)
            - torch.log(1 - torch.tanh(u) ** 2))


def _one_update(sac: SACLearner, seed: int = 0):
    torch.manual_seed(seed)
    eps = torch.randn(4, 1, dtype=torch.float64)  # the step draws pi(.|s)'s then pi(.|s')'s noise, [2B, A]
    torch.manual_seed(seed)
    metrics = sac.update(Batch({"obs": OBS}, ACTION, REWARD, {"obs": OBS}, DISCOUNT))
    return eps[:2, 0], eps[2:, 0], metrics


@pytest.mark.parametrize("actor_update", ["after_critic", "simultaneous"])
def test_one_step_by_hand(actor_update):
    sac = _sac(actor_update=actor_update)
    eps, next_eps, m = _one_update(sac)
    std = math.exp(LOG_STD)
    u, next_u = MU + std * eps, MU + std * next_eps
    a = torch.tanh(u)
    # y = r + gamma (1 - d)(min_i Q_targ,i - alpha log pi(a'|s')), J_Q = sum_i mean 1/2 (Q_i - y)^2
    y = REWARD.double() + DISCOUNT.double() * (min(Q_TARG) - ALPHA * _log_prob(next_u))
    loss_q = sum((0.5 * (q - y) ** 2).mean() for q in Q)
    torch.testing.assert_close(m["loss_q"].double(), loss_q, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(m["q"].item(), sum(Q) / 2)
    # The critics' first Adam step: biases by -lr sign(mean(Q_i - y)), the action weights by
    # -lr sign(mean((Q_i - y) a)); the obs weights get no gradient (zero observations) and stay.
    (layer,) = [m for m in sac.critic.net]
    for i, q in enumerate(Q):
        torch.testing.assert_close(layer.bias[i, 0, 0].item(), q - LR * torch.sign((q - y).mean()).item(), atol=1e-6,
                                   rtol=0)
        torch.testing.assert_close(layer.weight[i, 1, 0].item(),
                                   -LR * torch.sign(((q - y) * ACTION[:, 0].double()).mean()).item(), atol=1e-6, rtol=0)
        assert layer.weight[i, 0, 0].item() == 0.0
    # J_pi = mean(alpha log pi(a~|s) - min_i Q_i(s, a~)): after_critic on the stepped critics, simultaneous on the
    # critics before their step.
    stepped = actor_update == "after_critic"
    b = layer.bias.detach()[:, 0, 0].double() if stepped else torch.tensor(Q, dtype=torch.float64)
    w = layer.weight.detach()[:, 1, 0].double() if stepped else torch.zeros(2, dtype=torch.float64)

    def loss_pi(mu, log_std):
        u = mu + math.exp(log_std) * eps
        z = (u - mu) / math.exp(log_std)
        log_prob = -0.5 * z ** 2 - log_std - 0.5 * math.log(2 * math.pi) - torch.log(1 - torch.tanh(u) ** 2)
        q = b[:, None] + w[:, None] * torch.tanh(u)[None]
        return (ALPHA * log_prob - q.min(0).values).mean()

    torch.testing.assert_close(m["loss_pi"].double(), loss_pi(MU, LOG_STD), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(m["entropy"].double(), -_log_prob(u).mean(), rtol=1e-5, atol=1e-6)
    # The actor's first Adam step, against central differences of J_pi in its two biases.
    h = 1e-6
    grads = [(loss_pi(MU + h, LOG_STD) - loss_pi(MU - h, LOG_STD)) / (2 * h),
             (loss_pi(MU, LOG_STD + h) - loss_pi(MU, LOG_STD - h)) / (2 * h)]
    moved = sac.actor.head.bias.detach().double() - torch.tensor([MU, LOG_STD], dtype=torch.float64)
    torch.testing.assert_close(moved, -LR * torch.sign(torch.stack(grads)), atol=1e-6, rtol=0)
    # J(alpha) = -mean(log alpha (log pi + H_bar)), H_bar = -A = -1; log alpha's step is -lr sign(dJ/dlog alpha).
    log_prob = _log_prob(u)
    torch.testing.assert_close(m["loss_alpha"].double(), -(math.log(ALPHA) * (log_prob - 1.0)).mean(), rtol=1e-5,
                               atol=1e-6)
    torch.testing.assert_close(sac.log_alpha.item(),
                               math.log(ALPHA) - LR * torch.sign(-(log_prob - 1.0).mean()).item(), atol=1e-6, rtol=0)
    # Polyak: theta_targ <- (1 - tau) theta_targ + tau theta, after the critics' step.
    (target,) = [m for m in sac.critic_target.net]
    torch.testing.assert_close(target.bias.detach()[:, 0, 0],
                               (1 - TAU) * torch.tensor(Q_TARG) + TAU * layer.bias.detach()[:, 0, 0])


def test_eager_and_compiled_are_one_step():
    """Compiled (forward, backward, Adam and Polyak in one graph) the step writes what it writes eagerly."""
    from softac.fast import compiler_available

    if not compiler_available():
        pytest.skip("torch.compile needs a C++ compiler")
    eager, compiled = _sac(), _sac(compile="on")
    assert compiled.compile_update()
    for seed in range(3):
        m_eager, m_compiled = _one_update(eager, seed)[2], _one_update(compiled, seed)[2]
        for k in m_eager:
            torch.testing.assert_close(m_compiled[k], m_eager[k], rtol=1e-5, atol=1e-6)
    assert compiled._step.compiled  # it did not fall back to eager
    for a, b in zip(eager.state_dict()["critic"].values(), compiled.state_dict()["critic"].values()):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("actor_update", ["after_critic", "simultaneous"])
def test_policy_delay_is_the_critics_step_between_full_ones(actor_update):
    """algo.policy_delay 2 through the step (its critics-only variant at odd updates, Polyak every update) writes
    what the module path writes, and the rows between actor steps show the actor's last figures."""
    from test_fast_path import ACT, SPACE as SPACE6, _buffer

    def learner(pure):
        torch.manual_seed(0)
        sac = SACLearner(SACConfig(hidden_sizes=(16,), batch_size=32, policy_delay=2, precision="fp32-fused",
                                   actor_update=actor_update, compile="off"), SPACE6, ACT)
        assert isinstance(sac._step, SACUpdate)
        sac.pure_step = pure
        return sac

    runs = []
    for pure in (True, False):
        sac, buf = learner(pure), _buffer()
        torch.manual_seed(1)
        runs.append((sac, [sac.update(buf.sample()) for _ in range(4)]))
    (pure, m_pure), (module, m_module) = runs
    for a, b in zip(m_pure, m_module):
        assert a.keys() == b.keys()
        for k in a:
            torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6, msg=k)
    torch.testing.assert_close(m_pure[2]["loss_pi"], m_pure[1]["loss_pi"])  # update 3: the critics' step alone
    for net in ("actor", "critic", "critic_target"):
        for (k, a), b in zip(getattr(pure, net).state_dict().items(), getattr(module, net).state_dict().values()):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=f"{net}.{k}")
    assert pure.critic_opt.state_dict()["state"][0]["step"] == 4 and pure.actor_opt.state_dict()["state"][0]["step"] == 2
