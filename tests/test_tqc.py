"""TQC's quantile critics and the critics' layer norm: the loss and the truncated target on numbers worked by hand,
the hand-written update against autograd, the settings' refusals, and a run through the CLI."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from softac.algos.sac import SACLearner
from softac.config import ConfigError, SACConfig, load_config
from softac.algos.critics import QuantileCritics
from softac.losses.tqc import (mean_quantile, quantile_critic_loss, quantile_critic_loss_and_grad,
                               quantile_critic_loss_fused, quantile_fractions, truncated_quantile_target)
from softac.nets import FlatEncoder, QEnsemble

from test_fast_path import ACT, SPACE, _assert_same_steps, _obs, _one_thread, _pair  # noqa: F401 (autouse fixture)


def test_truncated_target_by_hand():
    """Critics [1, 5, 9] and [2, 3, 20], one dropped per critic: the pooled, sorted [1, 2, 3, 5, 9, 20] keeps
    [1, 2, 3, 5]; with r = 1, gamma (1 - d) = 0.5, alpha = 0.1, log pi = -2: y = 1 + 0.5 (z + 0.2)."""
    next_quantiles = torch.tensor([[[1.0, 5.0, 9.0], [0.0, 0.0, 0.0]],
                                   [[2.0, 3.0, 20.0], [4.0, 4.0, 4.0]]])  # [N=2, B=2, M=3]
    y = truncated_quantile_target(torch.tensor([1.0, -1.0]), torch.tensor([0.5, 0.0]), next_quantiles,
                                  torch.tensor([-2.0, -2.0]), torch.tensor(0.1), drop_per_critic=1)
    torch.testing.assert_close(y.sort(-1).values, torch.tensor([[1.6, 2.1, 2.6, 3.6], [-1.0, -1.0, -1.0, -1.0]]))
    none_dropped = truncated_quantile_target(torch.zeros(2), torch.ones(2), next_quantiles, torch.zeros(2),
                                             torch.tensor(0.0), drop_per_critic=0)
    torch.testing.assert_close(none_dropped[0].sort().values, torch.tensor([1.0, 2.0, 3.0, 5.0, 9.0, 20.0]))


def test_quantile_huber_loss_by_hand():
    """M = 2 (tau = 1/4, 3/4), target atoms y = [0.5, 3]; rho = |tau - 1{u<0}| Huber(u), u = y - theta.
    Critic 1, theta = [0, 1]: u = (0.5, 3 | -0.5, 2): 1/4*0.125 + 1/4*2.5 + 1/4*0.125 + 3/4*1.5 = 1.8125, / 4 pairs.
    Critic 2, theta = [2, 2]: u = (-1.5, 1 | -1.5, 1): 3/4*1 + 1/4*0.5 + 1/4*1 + 3/4*0.5 = 1.5, / 4 pairs."""
    torch.testing.assert_close(quantile_fractions(2), torch.tensor([0.25, 0.75]))
    theta = torch.tensor([[[0.0, 1.0]], [[2.0, 2.0]]], requires_grad=True)  # [N=2, B=1, M=2]
    y = torch.tensor([[0.5, 3.0]])
    loss = quantile_critic_loss(theta, y)
    torch.testing.assert_close(loss, torch.tensor(1.8125 / 4 + 1.5 / 4))
    loss.backward()
    loss_too, grad = quantile_critic_loss_and_grad(theta.detach(), y)
    torch.testing.assert_close(grad, theta.grad)
    torch.testing.assert_close(loss_too, loss.detach())
    # theta_1^1 = 0: -(1/4 * 0.5 + 1/4 * clamp(3) = 1) / (B M K = 4)
    torch.testing.assert_close(grad[0, 0, 0], torch.tensor(-0.375 / 4))
    torch.testing.assert_close(mean_quantile(theta.detach()), torch.tensor([1.25]))


def test_the_fused_quantile_loss_is_the_loss_with_its_gradient():
    """J_Z's custom op (its forward computes dJ_Z / dtheta, its backward scales it) gives autograd's value and
    gradient of ``quantile_critic_loss`` on random quantiles and atoms with ties and |u| on both sides of 1, through a
    downstream factor; the single-source step's critic kind takes it, the reference's and a masked loss do not."""
    g = torch.Generator().manual_seed(0)
    theta = (2.0 * torch.randn(2, 8, 5, generator=g)).round(decimals=1).requires_grad_(True)  # [N, B, M]
    y = (2.0 * torch.randn(8, 7, generator=g)).round(decimals=1)  # [B, K]: rounded, so some u are exactly 0
    reference = quantile_critic_loss(theta, y)
    (grad_ref,) = torch.autograd.grad(3.0 * reference, theta)
    fused = quantile_critic_loss_fused(theta, y)
    (grad_fused,) = torch.autograd.grad(3.0 * fused, theta)
    torch.testing.assert_close(fused, reference)
    torch.testing.assert_close(grad_fused, grad_ref)
    kind = QuantileCritics(2, fused_loss=True)
    torch.testing.assert_close(kind.loss(theta, y), reference)
    mask = torch.ones(8)
    mask[:3] = 0.0
    torch.testing.assert_close(kind.loss(theta, y, mask), quantile_critic_loss(theta, y, mask))


def test_the_fit_quantiles_are_the_target_quantiles():
    """Minimising the loss over one critic's M quantiles against many atoms lands each at its tau's quantile of
    the atoms (away from kappa's smoothing): the loss fits quantiles, not the mean."""
    atoms = torch.arange(400.0).unsqueeze(0)  # uniform on 0..399
    theta = torch.zeros(1, 1, 4)
    for _ in range(200):  # gradient descent on J_Z (its gradient is checked against autograd above)
        theta -= 400.0 * quantile_critic_loss_and_grad(theta, atoms)[1]
    torch.testing.assert_close(theta.flatten(), torch.tensor([50.0, 150.0, 250.0, 350.0]), atol=3.0, rtol=0)


@pytest.mark.parametrize("hand_written", [True, False], ids=["hand-written", "autograd"])
@pytest.mark.parametrize("variant", [dict(actor_update="after_critic"),
                                     dict(actor_update="simultaneous", n_critics=3, top_quantiles_to_drop=3,
                                          reward_scale=2.0, learn_alpha=False, alpha=0.3)],
                         ids=["after_critic", "simultaneous-3critics-fixed"])
def test_fused_tqc_update_matches_reference(variant, hand_written):
    """TQC on the fused path (hand-written gradients, and autograd through the fused nodes) takes the plain
    autograd update's steps: metrics, weights, targets, alpha and both Adams' state."""
    ref, fast = _pair("fp32-fused", critic="quantile", n_quantiles=5, **variant)
    assert fast.pure_step
    assert ref.critic(_obs(4), torch.zeros(4, ACT)).shape == (variant.get("n_critics", 2), 4, 5)  # [N, B, M]
    fast.pure_step = hand_written
    _assert_same_steps(ref, fast, 3)


def test_layer_norm_critics_by_hand_and_on_the_autograd_path():
    """Each hidden layer is Linear -> LayerNorm (the member's own gain and bias) -> ReLU; the critics keep the plain
    modules, so the update is autograd's with the fused actor, and it takes the fp32 reference's steps."""
    torch.manual_seed(0)
    q = QEnsemble(FlatEncoder(SPACE, ("obs",)), ACT, (8, 8), n_critics=2, layer_norm=True)
    with torch.no_grad():
        for ln in (q.net[1], q.net[4]):
            ln.weight.uniform_(0.5, 1.5)
            ln.bias.uniform_(-0.5, 0.5)
    obs, action = _obs(5), torch.rand(5, ACT)
    x = torch.cat([obs["obs"], action], -1)
    expected = []
    for i in range(2):
        h = x
        for lin, ln in ((q.net[0], q.net[1]), (q.net[3], q.net[4])):
            z = h @ lin.weight[i] + lin.bias[i]
            h = torch.relu(F.layer_norm(z, (8,), ln.weight[i, 0], ln.bias[i, 0]))
        expected.append((h @ q.net[6].weight[i] + q.net[6].bias[i]).squeeze(-1))
    torch.testing.assert_close(q(obs, action), torch.stack(expected))
    ref, fast = _pair("fp32-fused", critic_layer_norm=True, critic="quantile", n_quantiles=3)
    assert fast.critic.fused is None and fast.actor.fused is not None and not fast.pure_step
    _assert_same_steps(ref, fast, 2)


@pytest.mark.parametrize("overrides, message", [
    (dict(critic="quantile", aggregation="mean"), "aggregation=mean does not apply to algo.critic=quantile"),
    (dict(n_quantiles=50), "apply to quantile critics only"),
    (dict(critic="quantile", n_quantiles=4, top_quantiles_to_drop=4), "leaves no quantile"),
    (dict(critic="distributional"), "expected one of 'expected', 'quantile'"),
])
def test_settings_that_do_not_combine_are_one_line(overrides, message):
    with pytest.raises(ConfigError, match=message) as e:
        load_config("pendulum", [f"algo.{k}={v}" for k, v in overrides.items()])
    assert "\n" not in str(e.value)
    SACConfig(critic="quantile", n_quantiles=4, top_quantiles_to_drop=3)  # the largest valid drop


def test_tqc_trains_through_the_cli(tmp_path, capsys):
    """A short TQC run with layer norm, through the command line: it trains, logs finite losses and evaluates."""
    from softac.cli import main

    run = tmp_path / "tqc"
    assert main(["train", "pendulum", "--run-dir", str(run), "algo.critic=quantile", "algo.n_quantiles=5",
                 "algo.critic_layer_norm=true", "algo.hidden_sizes=[16,16]", "algo.batch_size=16",
                 "algo.learning_starts=100", "run.total_steps=300", "run.eval_episodes=1", "run.log_every=100",
                 "run.progress=false"]) == 0
    assert "final eval: return" in capsys.readouterr().out
    rows = (run / "train.csv").read_text().splitlines()
    header, last = rows[0].split(","), rows[-1].split(",")
    assert torch.isfinite(torch.tensor(float(last[header.index("loss_q")])))


def test_evaluation_gives_the_mean_return_of_the_successful_episodes():
    """Report 003 tests a walker by its success rate and the mean return of its successful episodes: episodes
    with seeds 0..3 return 10 x seed and succeed on even seeds, so 50 % succeed and their mean return is 10."""
    import gymnasium as gym
    import numpy as np

    from softac.config import EnvConfig
    from softac.train.evaluate import evaluate, format_eval

    class OneStep(gym.Env):
        observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            self.seed_ = seed
            return np.zeros(1, np.float32), {}

        def step(self, action):
            return np.zeros(1, np.float32), 10.0 * self.seed_, True, False, {"is_success": self.seed_ % 2 == 0}

    class Zero:
        def act(self, obs, deterministic=True):
            return torch.zeros(1, 1)

    res = evaluate(Zero(), EnvConfig(id="OneStep"), 4, 0, factory=lambda render_mode=None: OneStep())
    assert res["success_rate"] == 0.5 and res["success_return_mean"] == 10.0 and res["return_mean"] == 15.0
    assert "mean return of the successful episodes 10.0" in format_eval(res)
