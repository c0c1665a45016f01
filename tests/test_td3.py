"""TD3 and DDPG: the smoothed target on hand numbers, the policy delay, OU noise, resume, learning on Pendulum."""

import math
import statistics

import pytest
import torch

from softac.algos.td3 import TD3Learner
from softac.algos.td3_step import TD3Update
from softac.buffers.replay import Batch
from softac.config import load_config
from softac.envs import make_env
from softac.losses.td3 import clipped_double_q_target, deterministic_policy_loss, target_policy_smoothing
from softac.noise import GaussianNoise, OrnsteinUhlenbeckNoise
from softac.train import train

DDPG = ["algo.n_critics=1", "algo.policy_delay=1", "algo.target_noise=0.0"]


def test_target_policy_smoothing_on_hand_numbers():
    mu_targ = torch.tensor([[0.5, -0.9], [0.2, 0.0]])
    eps = torch.tensor([[0.7, -0.3], [-0.1, 0.6]])
    # Noise clipped to [-0.5, 0.5] first, then the action to [-1, 1]:
    # [0.5 + 0.5, -0.9 - 0.3] = [1.0, -1.2] -> [1.0, -1.0];  [0.2 - 0.1, 0.0 + 0.5] = [0.1, 0.5].
    out = target_policy_smoothing(mu_targ, eps, noise_clip=0.5)
    assert torch.allclose(out, torch.tensor([[1.0, -1.0], [0.1, 0.5]]))


def test_clipped_double_q_target_on_hand_numbers():
    from softac.losses.sac import aggregate

    q_next = torch.tensor([[3.0, -1.0], [2.0, 4.0]])  # [N=2 critics, B=2]
    reward = torch.tensor([1.0, 0.5])
    discount = torch.tensor([0.99, 0.0])  # the second transition is terminal
    y = clipped_double_q_target(reward, discount, aggregate(q_next, "min"))
    # y_0 = 1 + 0.99 * min(3, 2) = 2.98;  y_1 = 0.5 + 0 * min(-1, 4) = 0.5
    assert torch.allclose(y, torch.tensor([2.98, 0.5]))
    assert deterministic_policy_loss(torch.tensor([1.0, 3.0])).item() == -2.0


def _batch(obs_dim=3, action_dim=1, n=16):
    g = torch.Generator().manual_seed(0)
    obs = {"obs": torch.randn(n, obs_dim, generator=g)}
    nxt = {"obs": torch.randn(n, obs_dim, generator=g)}
    return Batch(obs, torch.rand(n, action_dim, generator=g) * 2 - 1, torch.randn(n, generator=g), nxt,
                 torch.full((n,), 0.99))


def _flat(module):
    return torch.cat([p.detach().flatten().clone() for p in module.parameters()])


def test_actor_and_targets_update_every_d_critic_steps():
    cfg = load_config("pendulum", ["algo=td3", "algo.policy_delay=3", "algo.hidden_sizes=[16,16]"]).algo
    env = make_env(load_config("pendulum").env)
    algo = TD3Learner(cfg, env.observation_space, 1)
    batch = _batch()
    changed_actor, changed_target, changed_critic = [], [], []
    for _ in range(7):
        a, t, c = _flat(algo.actor), _flat(algo.critic_target), _flat(algo.critic)
        algo.update(batch)
        changed_actor.append(not torch.equal(a, _flat(algo.actor)))
        changed_target.append(not torch.equal(t, _flat(algo.critic_target)))
        changed_critic.append(not torch.equal(c, _flat(algo.critic)))
    assert changed_critic == [True] * 7
    assert changed_actor == [False, False, True, False, False, True, False]
    assert changed_target == changed_actor
    assert algo.critic_updates == 7 and algo.actor_updates == 2


def test_ou_noise_reverts_to_mu_with_the_stated_variance():
    theta, sigma, mu, dt = 0.5, 0.3, 0.2, 0.05
    torch.manual_seed(0)
    # Without diffusion the state decays to mu geometrically: x_t - mu = (1 - theta dt)^t (x_0 - mu).
    quiet = OrnsteinUhlenbeckNoise(theta, 0.0, mu, dt, action_dim=1)
    quiet.sample(1)
    quiet.x.fill_(2.0)
    for _ in range(40):
        x = quiet.sample(1)
    assert x.item() == pytest.approx(mu + (1 - theta * dt) ** 40 * (2.0 - mu), rel=1e-5)
    # With diffusion, many independent envs after 40 time constants: N(mu, sigma^2 dt / (1 - (1 - theta dt)^2)),
    # which is sigma^2 / (2 theta) as dt -> 0.
    ou = OrnsteinUhlenbeckNoise(theta, sigma, mu, dt, action_dim=2)
    for _ in range(int(40 / (theta * dt))):
        x = ou.sample(4000)
    stationary = sigma**2 * dt / (1 - (1 - theta * dt) ** 2)
    assert x.mean().item() == pytest.approx(mu, abs=0.01)
    assert x.var().item() == pytest.approx(stationary, rel=0.05)
    assert stationary == pytest.approx(sigma**2 / (2 * theta), rel=0.02)
    # Successive samples are correlated (that is the point of OU), Gaussian noise is not.
    y = ou.sample(4000)
    assert torch.corrcoef(torch.stack([x.flatten(), y.flatten()]))[0, 1] > 0.9
    g = GaussianNoise(sigma, 2)
    a, b = g.sample(4000), g.sample(4000)
    assert abs(torch.corrcoef(torch.stack([a.flatten(), b.flatten()]))[0, 1]) < 0.05
    assert a.std().item() == pytest.approx(sigma, rel=0.05)
    # An episode end resets that env's state to mu, the others keep theirs.
    done = torch.zeros(4000, dtype=torch.bool)
    done[:10] = True
    keep = ou.x[10:].clone()
    ou.reset(done)
    assert torch.all(ou.x[:10] == mu) and torch.equal(ou.x[10:], keep)


def _tiny(*extra):
    return load_config("pendulum", ["algo=td3", "algo.hidden_sizes=[32,32]", "algo.batch_size=32",
                                    "algo.learning_starts=200", "algo.exploration=ou", "algo.exploration_sigma=0.3",
                                    "run.total_steps=600", "run.eval_every=100000", "run.eval_episodes=1",
                                    "run.checkpoint_every=300", "run.log_every=100", "run.progress=false",
                                    "buffer.capacity=10000", "buffer.save_with_checkpoint=true", *extra])


def test_td3_with_ou_noise_resumes_exactly(straight_and_resumed):
    (_, a, sa), (_, b, sb) = straight_and_resumed(_tiny)
    assert sa["updates"] == sb["updates"] > 300
    for m in ("actor", "critic", "actor_target", "critic_target"):
        assert torch.equal(_flat(getattr(a, m)), _flat(getattr(b, m))), m
    assert torch.equal(sa["algo"]["noise"]["x"], sb["algo"]["noise"]["x"])


# DDPG's deterministic actor, with one critic, no target smoothing and no delay, collapses now and then (some
# start states no longer swing up: about -1,000 each) in the few thousand steps after it first learns the
# swing-up, whichever update runs: evaluated once at 6,000 steps it fell below -700 for 2 seeds of 6, each
# collapse lasting two evaluations 500 steps apart. With the DDPG paper's slower actor (half the critic's learning
# rate here) and 2,000 more steps the collapses are rarer and lone, and the median of the last three evaluations
# reads past one: 18 runs (seeds 0-11 on the single-source step, 0-5 on the hand-written update it replaced)
# scored -147 to -546.
LEARNS = {"td3": ["run.total_steps=6000", "run.eval_every=100000"],
          "ddpg": [*DDPG, "algo.lr_actor=5e-4", "run.total_steps=8000", "run.eval_every=500"]}


@pytest.mark.parametrize("variant", ["td3", "ddpg"])
def test_learns_pendulum(tmp_path, variant):
    # Untrained (and uniformly random) policies score about -1200 to -1500 on Pendulum-v1. For 64-unit layers
    # the fused fp32 kernels are the fastest path (bf16, auto's choice where the CPU has it, pays off from ~256
    # units; the delay and resume tests run auto).
    cfg = load_config("pendulum", ["algo=td3", "algo.hidden_sizes=[64,64]", "algo.precision=fp32-fused",
                                   "algo.batch_size=128", "algo.learning_starts=1000", "run.eval_episodes=5",
                                   "run.progress=false", "run.threads=1", "run.seed=0", *LEARNS[variant]])
    res = train(cfg, run_dir=tmp_path / variant)
    # TD3: its one evaluation, at the end; DDPG: the median of its last three (7,000, 7,500 and 8,000 steps).
    last = [r for _, r in res.evals[-3:]]
    assert len(last) == (1 if variant == "td3" else 3) and last[-1] == res.final_eval["return_mean"]
    assert statistics.median(last) > -700, last
    assert math.isfinite(res.final_eval["return_mean"])


def _td3_pair(variant, precision="fp32-fused", **extra):
    """(reference, fast) TD3s with the same weights: the module path (plain fp32 autograd), and the single-source
    step (``softac.algos.td3_step``: autograd over ``softac.losses`` through the fused MLPs)."""
    over = ["algo=td3", "algo.hidden_sizes=[16,16]", "algo.lr_actor=1e-2", "algo.lr_critic=1e-2",
            *(DDPG if variant == "ddpg" else []), *(["algo.n_critics=3", "algo.aggregation=median"]
                                                    if variant == "median3" else []),
            *(f"algo.{k}={v}" for k, v in extra.items())]
    space = make_env(load_config("pendulum").env).observation_space
    torch.manual_seed(0)
    ref = TD3Learner(load_config("pendulum", [*over, "algo.precision=fp32"]).algo, space, 1)
    torch.manual_seed(0)
    fast = TD3Learner(load_config("pendulum", [*over, f"algo.precision={precision}"]).algo, space, 1)
    fast.load_state_dict(ref.state_dict())
    assert fast.pure_step and not ref.pure_step and type(fast._step) is TD3Update
    return ref, fast


def _assert_same_td3_steps(ref, fast, n=4):
    batch = _batch()
    runs = []
    for algo in (ref, fast):
        torch.manual_seed(1)
        runs.append([algo.update(batch) for _ in range(n)])
    for a, b in zip(*runs):
        assert a.keys() == b.keys()
        for k in a:
            torch.testing.assert_close(b[k], a[k], rtol=1e-4, atol=1e-5)
    s_ref, s_fast = ref.state_dict(), fast.state_dict()
    for part in ("actor", "critic", "actor_target", "critic_target"):
        for k in s_ref[part]:
            torch.testing.assert_close(s_fast[part][k], s_ref[part][k], rtol=1e-4, atol=1e-6)
    for part in ("critic_opt", "actor_opt"):  # Adam saw the same gradients, and its state reads as torch's
        for k, v in s_ref[part]["state"].items():
            torch.testing.assert_close(s_fast[part]["state"][k]["step"], v["step"])
            torch.testing.assert_close(s_fast[part]["state"][k]["exp_avg"], v["exp_avg"], rtol=1e-3, atol=1e-7)
    assert (fast.critic_updates, fast.actor_updates) == (ref.critic_updates, ref.actor_updates)


@pytest.mark.parametrize("variant", ["td3", "ddpg", "median3"])
def test_single_source_step_matches_the_reference(variant):
    """TD3's and DDPG's single-source critic and actor steps (smoothing, delay, Polyak of both targets) take
    the module reference's steps in fp32."""
    _assert_same_td3_steps(*_td3_pair(variant))


def test_td3_has_one_fast_update_its_single_source_step():
    """No hand-written TD3 update is left to fall back on: at either fused precision the update is the
    single-source step, and only the plain fp32 modules take the module path."""
    from softac import fast
    from softac.learners import LEARNERS

    entry = LEARNERS["td3"]
    assert entry.step_class is TD3Update and entry.hand_written is None and "td3" not in fast.HAND_WRITTEN
    space = make_env(load_config("pendulum").env).observation_space
    for precision, step in (("auto", TD3Update), ("bf16", TD3Update), ("fp32-fused", TD3Update), ("fp32", None)):
        cfg = load_config("pendulum", ["algo=td3", "algo.hidden_sizes=[16,16]", f"algo.precision={precision}"]).algo
        algo = TD3Learner(cfg, space, 1)
        assert (None if algo._step is None else type(algo._step)) is step, precision


@pytest.mark.skipif(not __import__("softac.fast.compiled", fromlist=["x"]).compiler_available(),
                    reason="torch.compile needs a C++ compiler")
def test_compiled_update_matches_the_reference():
    ref, fast = _td3_pair("td3", compile="on")
    assert fast.compile_update() and fast._step.compiled
    _assert_same_td3_steps(ref, fast)
    assert fast._step.compiled  # it did not fall back to eager


def test_the_loop_restarts_ou_noise_at_every_episode_end_truncations_included(tmp_path, monkeypatch):
    """Through the collector: with 50-step episodes (time-limit truncations) the OU state of an env is
    back at mu right after each of its episode ends, and carries over every other step."""
    from softac.noise import OrnsteinUhlenbeckNoise

    seen = []
    reset = OrnsteinUhlenbeckNoise.reset

    def spy(self, done=None):
        before = None if self.x is None else self.x.clone()
        reset(self, done)
        seen.append((torch.as_tensor(done).clone(), before, None if self.x is None else self.x.clone()))

    monkeypatch.setattr(OrnsteinUhlenbeckNoise, "reset", spy)
    cfg = _tiny("env.max_episode_steps=50", "env.n_envs=2", "run.total_steps=240", "algo.learning_starts=20",
                "algo.ou_mu=0.25")
    train(cfg, run_dir=tmp_path)
    ends = [i for i, (done, _, _) in enumerate(seen) if done.any()]
    assert ends == [49, 99]  # vector step 50 and 100 of each env (2 envs: 240 steps = 120 vector steps)
    for i, (done, before, after) in enumerate(seen):
        if before is None:
            continue  # random warm-up actions: no noise drawn yet
        assert torch.all(after[done] == 0.25) and torch.equal(after[~done], before[~done]), i
