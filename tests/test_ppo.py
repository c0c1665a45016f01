"""PPO: GAE on a hand-worked rollout with a truncation, the clipped losses, normalisation kept for evaluation,
exact resume mid-rollout, several envs through the vector API, and learning InvertedPendulum."""

import math

import numpy as np
import pytest
import torch

from softac.algos.ppo import RunningMeanStd
from softac.buffers.rollout import RolloutBuffer
from softac.config import load_config
from softac.losses.ppo import (clipped_surrogate_loss, diagonal_gaussian_log_prob, generalized_advantage_estimate,
                               value_loss)
from softac.policy import load_learner
from softac.train import train


def test_gae_on_a_hand_worked_four_step_rollout_with_a_truncation():
    gamma, lam = 0.9, 0.8
    buf = RolloutBuffer(4, 1, {"obs": (1,)}, 1)
    # Step 1 ends in a time limit (V of its final obs = 3.0 is kept); step 3 ends in a termination.
    rows = [(1.0, 0.5, 0, 0, 0.0), (2.0, 1.0, 0, 1, 3.0), (3.0, 1.5, 0, 0, 0.0), (4.0, 2.0, 1, 1, 0.0)]
    for r, v, term, done, nv in rows:
        buf.add({"obs": torch.zeros(1, 1)}, torch.zeros(1, 1), torch.zeros(1), torch.tensor([v]), torch.tensor([r]),
                torch.tensor([term]), torch.tensor([done]), torch.tensor([nv]))
    next_value = buf.bootstrapped_next_value(last_value=torch.tensor([99.0]))  # unused: the last step terminated
    assert next_value[:, 0].tolist() == [1.0, 3.0, 2.0, 0.0]
    adv, ret = generalized_advantage_estimate(buf.reward, buf.value, next_value, buf.terminated, buf.done, gamma, lam)
    # delta = r + gamma (1 - term) V' - V:  [1 + .9*1 - .5, 2 + .9*3 - 1, 3 + .9*2 - 1.5, 4 - 2] = [1.4, 3.7, 3.3, 2.0]
    # A_3 = 2.0;  A_2 = 3.3 + .72 * 2.0 = 4.74;  A_1 = 3.7 (the episode ended: nothing flows back);  A_0 = 1.4 + .72 * 3.7
    expected = [1.4 + 0.72 * 3.7, 3.7, 3.3 + 0.72 * 2.0, 2.0]
    assert adv[:, 0].tolist() == pytest.approx(expected)
    assert ret[:, 0].tolist() == pytest.approx([a + v for a, (_, v, *_) in zip(expected, rows)])


def test_gae_bootstraps_the_last_step_from_the_given_value():
    buf = RolloutBuffer(2, 1, {"obs": (1,)}, 1)
    for _ in range(2):
        buf.add({"obs": torch.zeros(1, 1)}, torch.zeros(1, 1), torch.zeros(1), torch.tensor([1.0]), torch.tensor([0.0]),
                torch.tensor([0]), torch.tensor([0]), torch.tensor([0.0]))
    nv = buf.bootstrapped_next_value(torch.tensor([5.0]))
    adv, _ = generalized_advantage_estimate(buf.reward, buf.value, nv, buf.terminated, buf.done, 0.5, 1.0)
    # delta_1 = 0 + .5 * 5 - 1 = 1.5;  delta_0 = .5 * 1 - 1 = -0.5;  A_0 = -0.5 + .5 * 1.5 = 0.25
    assert adv[:, 0].tolist() == pytest.approx([0.25, 1.5])


@pytest.mark.parametrize("ratio, advantage, expected", [
    (1.1, 2.0, -2.2),    # inside the clip range: -r A
    (1.5, 2.0, -2.4),    # above 1 + eps with A > 0: clipped to -(1.2 * 2)
    (0.5, 2.0, -1.0),    # below 1 - eps with A > 0: the unclipped term is smaller, so it is kept (pessimism)
    (0.5, -1.0, 0.8),    # below 1 - eps with A < 0: clipped to -(0.8 * -1)
    (1.5, -1.0, 1.5),    # above 1 + eps with A < 0: the unclipped term is kept
])
def test_clipped_surrogate_inside_and_outside_the_clip(ratio, advantage, expected):
    log_prob = torch.tensor([math.log(ratio)], requires_grad=True)
    loss = clipped_surrogate_loss(log_prob, torch.zeros(1), torch.tensor([advantage]), clip_range=0.2)
    assert loss.item() == pytest.approx(expected)
    loss.backward()
    clipped = (ratio > 1.2 and advantage > 0) or (ratio < 0.8 and advantage < 0)
    # Where the clipped term is the minimum the objective is flat: no gradient pushes the ratio further.
    assert (log_prob.grad.item() == 0.0) == clipped


def test_value_loss_with_and_without_clipping():
    v, old, ret = torch.tensor([3.0]), torch.tensor([1.0]), torch.tensor([2.5])
    assert value_loss(v, ret).item() == pytest.approx(0.5 * 0.25)
    # V_clip = 1 + clip(2, -.5, .5) = 1.5: max((3 - 2.5)^2, (1.5 - 2.5)^2) = 1.0
    assert value_loss(v, ret, old, 0.5).item() == pytest.approx(0.5)


def test_running_mean_std_matches_the_batch_statistics():
    x = torch.randn(1000, 3, dtype=torch.float64) * torch.tensor([1.0, 5.0, 0.1]) + torch.tensor([2.0, -1.0, 0.0])
    rms = RunningMeanStd((3,))
    for chunk in x.split(137):
        rms.update(chunk)
    assert torch.allclose(rms.mean, x.mean(0), atol=1e-3)
    assert torch.allclose(rms.var, x.var(0, unbiased=False), rtol=1e-3)


def _tiny(*extra):
    return load_config("pendulum", ["algo=ppo", "algo.hidden_sizes=[32,32]", "algo.n_steps=128", "algo.batch_size=64",
                                    "algo.n_epochs=2", "run.total_steps=600", "run.eval_every=100000",
                                    "run.eval_episodes=1", "run.checkpoint_every=300", "run.log_every=100",
                                    "run.progress=false", *extra])


def test_normalisation_statistics_are_saved_and_used_by_the_deployed_actor(tmp_path):
    train(_tiny(), run_dir=tmp_path / "r")
    _, algo, state = load_learner(tmp_path / "r")
    norm = algo.actor.obs_norm.stats["obs"]
    assert norm.count.item() == pytest.approx(600, abs=1) and norm.mean.abs().sum() > 0
    assert "obs_norm.stats.obs.mean" in state["algo"]["actor"]
    assert state["algo"]["return_rms"]["count"].item() == pytest.approx(600, abs=1)
    obs = {"obs": torch.tensor([[0.3, -0.9, 4.0]])}
    x = ((obs["obs"].double() - norm.mean) / torch.sqrt(norm.var + 1e-8)).clamp(-10, 10).float()
    mean, _ = algo.actor.policy({"obs": x})
    assert torch.allclose(algo.actor.act(obs, True), mean.clamp(-1, 1))
    # Without the statistics the same weights would act differently.
    algo.actor.obs_norm.stats["obs"].mean.zero_()
    algo.actor.obs_norm.stats["obs"].var.fill_(1.0)
    assert not torch.allclose(algo.actor.act(obs, True), mean.clamp(-1, 1))


@pytest.mark.parametrize("tanh_mean", [False, True])
def test_the_numpy_rollout_step_computes_the_torch_one(tmp_path, tanh_mean):
    """The rollout's steps run the nets in numpy on the CPU; the torch path (other devices) gives the same
    action, log-prob and value, and both update the normaliser the same way."""
    from softac.train.loop import Trainer, prepare_run_dir

    cfg = _tiny("env.n_envs=2", f"algo.tanh_mean={str(tanh_mean).lower()}")
    prepare_run_dir(tmp_path / "r", False, False)
    algo = Trainer(cfg, tmp_path / "r").algo
    assert algo._numpy
    obs = {"obs": torch.tensor([[0.3, -0.9, 4.0], [-1.0, 0.2, -2.5]])}
    for p in [*algo.value.parameters(), *algo.actor.policy.net.parameters()]:  # away from the heads' small init
        p.data.normal_(0, 0.5)
    runs = []
    for numpy_step in (True, False):
        algo._numpy = numpy_step
        torch.manual_seed(3)
        rms = algo.actor.obs_norm.stats["obs"]
        saved = {k: v.clone() for k, v in rms.state_dict().items()}
        action = algo.act(obs)
        runs.append((action, *algo._pending[1:], rms.mean.clone()))
        rms.load_state_dict(saved)
    for a, b in zip(*runs):
        assert torch.allclose(torch.as_tensor(a), torch.as_tensor(b), atol=1e-5)
    _, log_prob, value = (torch.as_tensor(v) for v in runs[0][1:4])
    assert log_prob.shape == value.shape == (2,) and value.abs().sum() > 0


def test_resume_mid_rollout_reproduces_the_uninterrupted_run(straight_and_resumed):
    # 300 steps is 2 rollouts of 128 and 44 steps into the third: the partial rollout is in the checkpoint.
    (full, a, sa), (resumed, b, sb) = straight_and_resumed(_tiny)
    assert sa["updates"] == sb["updates"] == 4 * 2 * 2  # 4 rollouts x 2 epochs x 2 minibatches
    for k, v in sa["algo"]["actor"].items():
        assert torch.equal(v, sb["algo"]["actor"][k]), k
    assert full.final_eval["returns"] == resumed.final_eval["returns"]


def test_several_envs_through_the_vector_api(tmp_path):
    cfg = _tiny("env.n_envs=2", "algo.n_steps=64", "run.total_steps=256", "run.checkpoint_every=1000")
    res = train(cfg, run_dir=tmp_path / "v")
    _, algo, state = load_learner(tmp_path / "v")
    assert res.steps == 256 and state["updates"] == 2 * 2 * 2  # 256 / (64 x 2) rollouts x 2 epochs x 2 minibatches
    assert state["algo"]["n_envs"] == 2


def test_learns_inverted_pendulum(tmp_path):
    # An untrained policy balances for about 5-10 steps (return 5-10); 1000 is the maximum. At 10k steps seeds
    # 0-5 end anywhere between ~90 and 1000 (on either update path); by 16k they are at 700-1000.
    cfg = load_config("pendulum", ["env.id=InvertedPendulum-v5", "algo=ppo", "algo.hidden_sizes=[64,64]",
                                   "algo.n_steps=1024", "algo.batch_size=64", "run.total_steps=16384",
                                   "run.eval_every=100000", "run.eval_episodes=3", "run.progress=false",
                                   "run.threads=1", "run.seed=0"])
    res = train(cfg, run_dir=tmp_path / "ppo")
    assert res.final_eval["return_mean"] > 200, res.final_eval["return_mean"]


def _ppo_pair(*extra):
    """(reference, fast) PPOs with the same weights: plain fp32 autograd, and the fused nets' single-source step."""
    import gymnasium as gym
    from softac.algos.ppo import PPOLearner

    space = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)})
    over = ["algo.hidden_sizes=[16,16]", "algo.n_steps=32", "algo.batch_size=16", "algo.n_epochs=2", "algo.lr=3e-3", *extra]
    torch.manual_seed(0)
    ref = PPOLearner(_tiny(*over, "algo.precision=fp32").algo, space, 2)
    torch.manual_seed(0)
    fast = PPOLearner(_tiny(*over).algo, space, 2)
    fast.actor.load_state_dict(ref.actor.state_dict())
    fast.value.load_state_dict(ref.value.state_dict())
    assert fast._step is not None and ref._step is None
    return ref, fast


def _rollout(algo, seed=0):
    g = torch.Generator().manual_seed(seed)
    rollout = algo._rollout(1)
    for _ in range(rollout.n_steps):
        x = {"obs": torch.randn(1, 3, generator=g).numpy()}
        action = torch.randn(1, 2, generator=g).numpy()
        mean, log_std = algo._policy_step(x)
        log_prob = diagonal_gaussian_log_prob(mean, log_std, action) + 0.3 * torch.randn(1, generator=g).numpy()
        rollout.add(x, action, log_prob, algo._value_step(x), torch.randn(1, generator=g).numpy(),
                    np.zeros(1, bool), (torch.rand(1, generator=g) < 0.1).numpy(), np.zeros(1, np.float32))
    return rollout


@pytest.mark.skipif(not __import__("softac.fast.compiled", fromlist=["x"]).compiler_available(),
                    reason="torch.compile needs a C++ compiler")
def test_compiled_minibatch_step_matches_autograd():
    from softac.fast import PPO_COMPILE_MIN_UPDATES

    ref, fast = _ppo_pair("algo.compile=on", "algo.clip_range_vf=0.2")
    assert fast.compile_update(None) and fast._step.compiled  # on: whatever the run's length
    auto = _ppo_pair()[1]
    assert not auto.compile_update(PPO_COMPILE_MIN_UPDATES - 1) and auto.compile_update(PPO_COMPILE_MIN_UPDATES)
    metrics = []
    for algo in (ref, fast):
        rollout = _rollout(algo)
        torch.manual_seed(1)
        metrics.append(algo.update(rollout, torch.zeros(1)))
    for k in metrics[0]:
        torch.testing.assert_close(torch.as_tensor(metrics[1][k]), torch.as_tensor(metrics[0][k]), rtol=1e-4, atol=1e-6)
    for k, v in ref.actor.state_dict().items():
        torch.testing.assert_close(fast.actor.state_dict()[k], v, rtol=1e-4, atol=1e-6)
    assert fast._step.compiled  # it did not fall back to eager


def test_ppo_from_frames_acts_in_the_rollout_as_the_deployed_actor_does():
    """uint8 frames stay uint8 in the rollout and the update, so the CNN scales them the same way in the rollout's
    policy step, the minibatch update and the deployed (deterministic) actor."""
    import gymnasium as gym

    from softac.algos import PPOLearner

    space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (4, 40, 40), np.uint8),
                             "state": gym.spaces.Box(-1.0, 1.0, (3,), np.float32)})
    cfg = load_config("inverted-pendulum-ppo", ["algo.precision=fp32", "algo.n_steps=8"]).algo
    ppo = PPOLearner(cfg, space, 2, "cpu")
    rng = np.random.default_rng(0)
    obs = {"image": torch.as_tensor(rng.integers(0, 256, (1, 4, 40, 40), dtype=np.uint8)),
           "state": torch.as_tensor(rng.uniform(-1, 1, (1, 3)).astype(np.float32))}
    x = ppo.actor.obs_norm.normalize_numpy({k: v.numpy() for k, v in obs.items()}, update=False)
    mean, _ = ppo._policy_step(x)
    with torch.no_grad():
        deployed = ppo.actor.act(obs, deterministic=True).numpy()
    assert np.allclose(np.clip(mean, -1, 1), deployed, atol=1e-5)
    rollout = ppo._rollout(1)
    assert rollout.obs["image"].dtype == torch.uint8 and rollout.obs["state"].dtype == torch.float32
