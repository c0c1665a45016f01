"""CrossQ (batch-renormalised critics, no target critics): batch renormalisation and the joint pass on numbers
worked by hand, the update's target read from the online critics, policy_delay, the settings' refusals, and a run
through the CLI."""

from __future__ import annotations

import pytest
import torch

from softac.algos.sac import SACLearner
from softac.config import ConfigError, SACConfig, load_config
from softac.losses.crossq import batch_renorm, joint_q, update_running_stats
from softac.losses.sac import critic_loss, soft_target
from softac.nets import FlatEncoder, QEnsemble
from softac.nets.heads import EnsembleBatchRenorm

from test_fast_path import ACT, SPACE, _buffer, _obs, _one_thread  # noqa: F401 (autouse fixture)


def test_batch_renorm_by_hand():
    """Rows x = 1, 3: mu_B = 2, var_B = 1 (biased). Running mu = 0, var = 4 (sigma = 2): r = sigma_B / sigma = 1/2,
    d = (mu_B - mu) / sigma = 1, so x_hat = (-1, 1) * 1/2 + 1 = (0.5, 1.5): the running statistics' normalisation,
    which is what renormalisation is for, while the gradient still flows through the batch's."""
    x = torch.tensor([[1.0], [3.0]])
    mu, var = torch.zeros(1, 1), torch.full((1, 1), 4.0)
    torch.testing.assert_close(batch_renorm(x, mu, var, training=True, renorm=False, eps=0.0),
                               torch.tensor([[-1.0], [1.0]]))
    torch.testing.assert_close(batch_renorm(x, mu, var, training=True, renorm=True, eps=0.0),
                               torch.tensor([[0.5], [1.5]]))
    torch.testing.assert_close(batch_renorm(x, mu, var, training=False, renorm=True, eps=0.0),
                               torch.tensor([[0.5], [1.5]]))
    # Clipped: d_max = 0.5 keeps d at 0.5, r_max = 1.5 lets r = 1/2 only down to 2/3.
    torch.testing.assert_close(batch_renorm(x, mu, var, True, True, r_max=1.5, d_max=0.5, eps=0.0),
                               torch.tensor([[-2 / 3 + 0.5], [2 / 3 + 0.5]]))
    # r and d are constants for the gradient: d x_hat / d x is the batch normalisation's times r.
    xg = x.clone().requires_grad_(True)
    (batch_renorm(xg, mu, var, True, True, eps=0.0) * torch.tensor([[1.0], [0.0]])).sum().backward()
    plain = x.clone().requires_grad_(True)
    (batch_renorm(plain, mu, var, True, False, eps=0.0) * torch.tensor([[1.0], [0.0]])).sum().backward()
    torch.testing.assert_close(xg.grad, 0.5 * plain.grad)
    # The gain and bias folded in (affine) are gamma x_hat + beta, their gradients and x's included, in both modes.
    gamma, beta = torch.tensor([[2.0]], requires_grad=True), torch.tensor([[-1.0]], requires_grad=True)
    for training in (True, False):
        folded = batch_renorm(xg, mu, var, training, True, eps=0.0, affine=(gamma, beta))
        apart = batch_renorm(xg, mu, var, training, True, eps=0.0) * gamma + beta
        torch.testing.assert_close(folded, apart)
        w = torch.tensor([[1.0], [-3.0]])
        grads = [torch.autograd.grad((out * w).sum(), [xg, gamma, beta]) for out in (folded, apart)]
        for a, b in zip(*grads):
            torch.testing.assert_close(a, b)
    # Running statistics move by the momentum toward the batch's: mu 0 -> 0.2, var 4 -> 4 + 0.1 (1 - 4) = 3.7.
    update_running_stats(x, mu, var, 0.1)
    torch.testing.assert_close((mu, var), (torch.full((1, 1), 0.2), torch.full((1, 1), 3.7)))


def test_the_joint_pass_normalises_the_mixture_of_s_and_s_next():
    """Q(s, a) and Q(s', a') are one batch of 2B rows: the input layer's batch statistics are the mixture's, y reads
    Q(s', a') detached, and only Q(s, a) carries the gradient. In eval mode the critics read the running statistics,
    so one row's Q does not depend on the rest of its batch."""
    torch.manual_seed(0)
    q = QEnsemble(FlatEncoder(SPACE, ("obs",)), ACT, (8, 8), n_critics=2, batch_renorm=(1.0, 0)).train()
    first = q.net[0]
    assert isinstance(first, EnsembleBatchRenorm) and sum(isinstance(m, EnsembleBatchRenorm) for m in q.net) == 3
    obs, next_obs = _obs(4, seed=1), {"obs": _obs(4, seed=2)["obs"] + 5.0}
    action, next_action = torch.rand(4, ACT), torch.rand(4, ACT)
    q_sa, q_next = joint_q(q, obs, action, next_obs, next_action)
    assert q_sa.shape == q_next.shape == (2, 4) and q_sa.requires_grad and not q_next.requires_grad
    both = torch.cat([torch.cat([obs["obs"], action], -1), torch.cat([next_obs["obs"], next_action], -1)])
    # momentum 1: the running mean is the last training batch's, here the 8 stacked rows' (per member alike).
    torch.testing.assert_close(first.running_mean[0, 0], both.mean(0))
    torch.testing.assert_close(first.running_mean[1, 0], both.mean(0))
    q.eval()
    alone = q(obs, action)[:, :1]
    torch.testing.assert_close(q({"obs": obs["obs"][:1]}, action[:1]), alone)


def _crossq(**kw):
    cfg = dict(hidden_sizes=(16, 16), batch_size=32, crossq=True, batch_renorm_warmup=2, **kw)
    torch.manual_seed(0)
    return SACLearner(SACConfig(**cfg), SPACE, ACT)


def test_crossq_update_reads_the_online_critics_and_keeps_no_target():
    """y = r + gamma (1 - d)(min_i Q_i(s', a') - alpha log pi(a'|s')) from the online critics' joint pass; the
    critics' step is that of J_Q at this y; no target critics are kept or saved; the update is the single-source
    step's (the critics' modules unfused, their batch-renormalised forward a pure function it shares)."""
    sac = _crossq(aggregation="min")
    assert sac.critic_target is None and sac.pure_step and sac.critic.fused is None
    assert "critic_target" not in sac.state_dict()
    batch = _buffer().sample()
    ref = _crossq(aggregation="min")
    # By hand, on a copy: the same noise, the joint pass in training mode, y from its detached s' half.
    torch.manual_seed(7)
    torch.randn(batch.action.shape)  # a~'s noise, drawn first by the update
    with torch.no_grad():
        next_action, next_log_prob = ref.actor.sample(batch.next_obs)
    ref.critic.train()
    q, next_q = joint_q(ref.critic, batch.obs, batch.action, batch.next_obs, next_action)
    y = soft_target(batch.reward, batch.discount, next_q.min(0).values, next_log_prob, ref.log_alpha.exp().detach())
    loss = critic_loss(q, y)
    torch.manual_seed(7)
    metrics = sac.update(batch)
    torch.testing.assert_close(metrics["loss_q"], loss.detach())
    assert not sac.critic.training  # back to the running statistics for the actor and for evaluation
    steps = [m.steps for m in sac.critic.net if isinstance(m, EnsembleBatchRenorm)]
    assert all(int(s) == 1 for s in steps)  # one training pass: the joint one


def test_policy_delay_steps_the_actor_every_kth_update_and_resumes_exactly():
    sac = _crossq(policy_delay=3)
    buf = _buffer()
    actor0 = [p.detach().clone() for p in sac.actor.parameters()]
    critic0 = [p.detach().clone() for p in sac.critic.parameters()]
    moved = lambda ps, ref: any(not torch.equal(p, r) for p, r in zip(ps, ref))
    for _ in range(2):
        m = sac.update(buf.sample())
    assert "loss_pi" not in m and not moved(sac.actor.parameters(), actor0)
    assert moved(sac.critic.parameters(), critic0)
    m = sac.update(buf.sample())
    assert "loss_pi" in m and moved(sac.actor.parameters(), actor0)
    m4 = sac.update(buf.sample())
    torch.testing.assert_close(m4["loss_pi"], m["loss_pi"])  # between actor steps the rows show its last figures
    other = _crossq(policy_delay=3)
    other.load_state_dict(sac.state_dict())
    assert other.critic_steps == 4 and set(other._actor_metrics) == set(sac._actor_metrics)
    assert [int(m.steps) for m in other.critic.net if isinstance(m, EnsembleBatchRenorm)] == [4, 4, 4]


def test_adam_beta1_reaches_every_optimiser():
    sac = _crossq(adam_beta1=0.5)
    assert {opt.param_groups[0]["betas"] for opt in (sac.actor_opt, sac.critic_opt, sac.alpha_opt)} == {(0.5, 0.999)}


@pytest.mark.parametrize("overrides, message", [
    (dict(crossq="true", memory="lstm"), "crossq=true works on feed-forward critics"),
    (dict(crossq="true", critic_layer_norm="true"), "crossq=true works on feed-forward critics"),
    (dict(batch_renorm_warmup=5), "apply to CrossQ's critics only"),
    (dict(policy_delay=0), "policy_delay"),
])
def test_crossq_settings_that_do_not_combine_are_one_line(overrides, message):
    with pytest.raises(ConfigError, match=message) as e:
        load_config("pendulum", [f"algo.{k}={v}" for k, v in overrides.items()])
    assert "\n" not in str(e.value)


def test_crossq_tqc_trains_through_the_cli_and_keys_documents_it(tmp_path, capsys):
    """CrossQ with TQC's quantile critics, through the command line: it trains, resumes, logs finite losses."""
    from softac.cli import main

    run = tmp_path / "crossq"
    common = ["algo.crossq=true", "algo.critic=quantile", "algo.n_quantiles=5", "algo.policy_delay=3",
              "algo.hidden_sizes=[16,16]", "algo.batch_size=16", "algo.learning_starts=100", "run.eval_episodes=1",
              "run.log_every=100", "run.checkpoint_every=200", "run.progress=false"]
    assert main(["train", "pendulum", "--run-dir", str(run), "run.total_steps=200", *common]) == 0
    assert main(["train", "--resume", str(run), "run.total_steps=400"]) == 0
    rows = (run / "train.csv").read_text().splitlines()
    header, last = rows[0].split(","), rows[-1].split(",")
    assert last[0] == "400" and torch.isfinite(torch.tensor(float(last[header.index("loss_q")])))
    capsys.readouterr()
    assert main(["keys"]) == 0
    sac_keys = capsys.readouterr().out.split("[algo (sac)]")[1].split("[algo (")[0]
    assert "algo.crossq = False" in sac_keys and "batch renormalisation" in sac_keys
    assert "algo.policy_delay = 1" in sac_keys and "algo.adam_beta1 = 0.9" in sac_keys
