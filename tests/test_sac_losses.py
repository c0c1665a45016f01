"""SAC's equations on numbers a person can recompute."""

import math

import pytest
import torch

from softac.losses.sac import actor_loss, aggregate, alpha_loss, critic_loss, polyak_, soft_target, squashed_gaussian_log_prob


def test_squashed_gaussian_log_prob_matches_change_of_variables():
    mean = torch.tensor([[0.3, -1.2]])
    log_std = torch.tensor([[-0.5, 0.4]])
    u = torch.tensor([[1.1, -0.2]])
    # By hand: log N(u; mu, sigma) - log |d tanh(u)/du|, per dimension, summed.
    expected = 0.0
    for m, ls, x in zip(mean[0].tolist(), log_std[0].tolist(), u[0].tolist()):
        s = math.exp(ls)
        expected += -0.5 * ((x - m) / s) ** 2 - math.log(s) - 0.5 * math.log(2 * math.pi)
        expected -= math.log(1 - math.tanh(x) ** 2)
    got = squashed_gaussian_log_prob(mean, log_std, u)
    assert got.shape == (1,)
    assert got.item() == pytest.approx(expected, rel=1e-5)


def test_squashed_log_prob_stable_for_saturated_actions():
    lp = squashed_gaussian_log_prob(torch.zeros(1, 1), torch.zeros(1, 1), torch.tensor([[30.0]]))
    assert torch.isfinite(lp).all()  # the naive log(1 - tanh^2) would be log(0) = -inf


def test_aggregation_min_mean_median():
    q = torch.tensor([[1.0, 5.0], [3.0, 2.0], [2.0, 9.0]])  # [N=3, B=2]
    assert aggregate(q, "min").tolist() == [1.0, 2.0]
    assert aggregate(q, "mean").tolist() == pytest.approx([2.0, 16 / 3])
    assert aggregate(q, "median").tolist() == [2.0, 5.0]
    assert aggregate(q[:2], "median").tolist() == [2.0, 3.5]  # even N: mean of the middle two


@pytest.mark.parametrize("how,q_next", [("min", 1.0), ("mean", 2.0), ("median", 2.0)])
def test_soft_target_by_hand(how, q_next):
    q = torch.tensor([[1.0], [3.0], [2.0]])
    reward, alpha, log_prob, gamma = torch.tensor([0.5]), torch.tensor(0.2), torch.tensor([-1.5]), 0.99
    # Truncated (time limit): the bootstrap stays.  y = r + gamma (Q - alpha log pi)
    y = soft_target(reward, torch.tensor([gamma]), aggregate(q, how), log_prob, alpha)
    assert y.item() == pytest.approx(0.5 + 0.99 * (q_next + 0.2 * 1.5))
    # Terminated: discount = gamma (1 - 1) = 0, so y = r.
    y = soft_target(reward, torch.tensor([0.0]), aggregate(q, how), log_prob, alpha)
    assert y.item() == pytest.approx(0.5)


def test_critic_and_actor_loss_by_hand():
    q = torch.tensor([[1.0, 2.0], [0.0, 4.0]])
    y = torch.tensor([2.0, 2.0])
    # 1/2 * (mean((1-2)^2, 0) + mean((0-2)^2, (4-2)^2)) = 1/2 * (0.5 + 4)
    assert critic_loss(q, y).item() == pytest.approx(2.25)
    assert actor_loss(torch.tensor([-1.0, 1.0]), torch.tensor([3.0, 5.0]), torch.tensor(0.5)).item() == pytest.approx(-4.0)


def test_polyak_update():
    target, online = [torch.tensor([0.0, 10.0])], [torch.tensor([1.0, 0.0])]
    polyak_(target, online, 0.1)
    assert target[0].tolist() == pytest.approx([0.1, 9.0])


@pytest.mark.parametrize("entropy,direction", [(-1.0, -1), (-6.0, +1)])
def test_alpha_loss_moves_alpha_toward_target_entropy(entropy, direction):
    # target entropy -4: a policy with entropy -1 (too random) lowers alpha; with -6 it raises alpha.
    log_alpha = torch.tensor(0.0, requires_grad=True)
    opt = torch.optim.SGD([log_alpha], lr=0.1)
    log_prob = torch.full((8,), -entropy)
    for _ in range(5):
        opt.zero_grad()
        alpha_loss(log_alpha, log_prob, target_entropy=-4.0).backward()
        opt.step()
    assert math.copysign(1, log_alpha.item()) == direction
