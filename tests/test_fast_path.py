"""The fast SAC path computes what the reference path computes.

- the batched critic ensemble equals separate critics on the same weights;
- the fused MLP kernels (hand-written backward) equal autograd through the plain modules;
- one full SAC update on the fused kernels matches the reference update in fp32;
- bf16 keeps losses, master weights, gradients and optimizer state in fp32, and its low-precision
  weight copies follow every change of the masters (optimizer steps, Polyak, checkpoint loads).
"""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from softac.algos.common import adam, frozen, gradient_step, optimizer_step
from softac.algos.sac import SACLearner
from softac.buffers import ReplayBuffer
from softac.config import SACConfig
from softac.nets import FlatEncoder, QEnsemble, SquashedGaussianActor
from softac.fast import compiler_available
from softac.fast.mlp import ACTIVATIONS, FusedMLP, native_bf16

OBS, ACT = 6, 2
SPACE = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (OBS,), np.float32)})


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _obs(b=16, seed=0):
    return {"obs": torch.randn(b, OBS, generator=torch.Generator().manual_seed(seed))}


def _buffer(n=512, batch=32):
    buf = ReplayBuffer(n, SPACE, ACT, 0.99, batch, seed=0)
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((n, OBS)).astype(np.float32)
    term = (rng.random(n) < 0.05).astype(np.float32)
    buf.add({"obs": obs}, rng.uniform(-1, 1, (n, ACT)), rng.standard_normal(n), {"obs": np.roll(obs, -1, 0)}, term)
    return buf


def test_ensemble_equals_separate_critics():
    torch.manual_seed(0)
    q = QEnsemble(FlatEncoder(SPACE, ("obs",)), ACT, (16, 16), n_critics=3)
    linears = [m for m in q.net if not isinstance(m, nn.ReLU)]
    separate = []
    for i in range(3):
        layers = []
        for j, lin in enumerate(linears):
            fc = nn.Linear(*lin.weight.shape[1:])
            with torch.no_grad():
                fc.weight.copy_(lin.weight[i].t())
                fc.bias.copy_(lin.bias[i, 0])
            layers += [fc] + ([nn.ReLU()] if j < len(linears) - 1 else [])
        separate.append(nn.Sequential(*layers))
    obs, action = _obs(), torch.rand(16, ACT) * 2 - 1
    x = torch.cat([obs["obs"], action], -1)
    expected = torch.stack([net(x).squeeze(-1) for net in separate])
    torch.testing.assert_close(q(obs, action), expected, rtol=1e-5, atol=1e-6)
    q.use_fused(torch.float32)
    torch.testing.assert_close(q(obs, action), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("activation", ACTIVATIONS)
@pytest.mark.parametrize("net", ["actor", "critic"])
def test_fused_forward_backward_equals_autograd(activation, net):
    """A wrong formula shows as O(1) relative differences; float32 summation order only as ~1e-7."""
    torch.manual_seed(1)
    if net == "actor":
        ref = SquashedGaussianActor(FlatEncoder(SPACE, ("obs",)), ACT, (8, 8), activation)
    else:
        ref = QEnsemble(FlatEncoder(SPACE, ("obs",)), ACT, (8, 8), 2, activation)
    fused = copy.deepcopy(ref).use_fused(torch.float32)
    obs = _obs()
    outs = []
    for m in (ref, fused):
        action = (torch.rand(16, ACT, generator=torch.Generator().manual_seed(2)) * 2 - 1).requires_grad_(True)
        out = torch.cat(m(obs), -1) if net == "actor" else m(obs, action)
        weight = torch.randn(out.shape, generator=torch.Generator().manual_seed(3))
        (out * weight).sum().backward()
        outs.append((out.detach(), action.grad, [p.grad for p in m.parameters()]))
    (o1, a1, g1), (o2, a2, g2) = outs
    torch.testing.assert_close(o2, o1, rtol=1e-5, atol=1e-6)
    if net == "critic":
        torch.testing.assert_close(a2, a1, rtol=1e-5, atol=1e-6)
    for p1, p2 in zip(g1, g2):
        torch.testing.assert_close(p2, p1, rtol=1e-5, atol=1e-6)


def test_fused_frozen_critic_gives_input_gradients_only():
    torch.manual_seed(0)
    q = QEnsemble(FlatEncoder(SPACE, ("obs",)), ACT, (16, 16)).use_fused(torch.bfloat16)
    action = torch.zeros(8, ACT, requires_grad=True)
    with frozen(q):
        q(_obs(8), action).sum().backward()
    assert action.grad is not None and action.grad.abs().sum() > 0
    assert all(p.grad is None for p in q.parameters())


def _pair(precision, **kw):
    cfg = dict(hidden_sizes=(32, 32), batch_size=32, lr_actor=1e-3, lr_critic=1e-3, lr_alpha=1e-3, **kw)
    torch.manual_seed(0)
    ref = SACLearner(SACConfig(precision="fp32", **cfg), SPACE, ACT)
    torch.manual_seed(0)
    fast = SACLearner(SACConfig(precision=precision, **cfg), SPACE, ACT)
    fast.load_state_dict(ref.state_dict())
    return ref, fast


def _updates(algo, buf, n, seed=0):
    torch.manual_seed(seed)
    buf.generator.manual_seed(seed)
    return [algo.update(buf.sample()) for _ in range(n)]


def _assert_same_steps(ref, fast, n):
    """``n`` updates of ``fast`` take ``ref``'s steps: metrics, weights, temperature and both Adams' state."""
    buf = _buffer()
    m_ref, m_fast = _updates(ref, buf, n), _updates(fast, buf, n)
    for a, b in zip(m_ref, m_fast):
        assert a.keys() == b.keys()
        for k in a:
            torch.testing.assert_close(b[k], a[k], rtol=1e-4, atol=1e-5)
    s_ref, s_fast = ref.state_dict(), fast.state_dict()
    for part in ("actor", "critic", "critic_target"):
        for k in s_ref[part]:
            torch.testing.assert_close(s_fast[part][k], s_ref[part][k], rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(s_fast["log_alpha"], s_ref["log_alpha"])
    for part in ("critic_opt", "actor_opt"):  # Adam saw the same gradients, and its state reads as torch's
        for k, v in s_ref[part]["state"].items():
            torch.testing.assert_close(s_fast[part]["state"][k]["step"], v["step"])
            torch.testing.assert_close(s_fast[part]["state"][k]["exp_avg"], v["exp_avg"], rtol=1e-3, atol=1e-7)
            torch.testing.assert_close(s_fast[part]["state"][k]["exp_avg_sq"], v["exp_avg_sq"], rtol=1e-3, atol=1e-9)


@pytest.mark.parametrize("pure", [True, False], ids=["single-source", "autograd-modules"])
@pytest.mark.parametrize("variant", [dict(aggregation="min"), dict(aggregation="mean"),
                                     dict(aggregation="median", n_critics=3),
                                     dict(aggregation="median", n_critics=4, reward_scale=2.0),
                                     dict(aggregation="min", learn_alpha=False, alpha=0.3)],
                         ids=["min", "mean", "median3", "median4-scaled", "fixed-alpha"])
@pytest.mark.parametrize("actor_update", ["after_critic", "simultaneous"])
def test_fused_fp32_update_matches_reference(variant, pure, actor_update):
    """Both fused updates (the single-source step, and autograd through the fused nets' modules, which image
    encoders use) take the reference path's step, in either order of the critic and actor steps."""
    ref, fast = _pair("fp32-fused", actor_update=actor_update, **variant)
    assert fast.pure_step and not ref.pure_step
    fast.pure_step = pure
    _assert_same_steps(ref, fast, 3)


@pytest.mark.parametrize("variant", [dict(actor_update="after_critic"),
                                     dict(actor_update="simultaneous", aggregation="median", n_critics=3,
                                          learn_alpha=False, alpha=0.3, reward_scale=2.0)],
                         ids=["after_critic-min", "simultaneous-median3-fixed"])
@pytest.mark.skipif(not compiler_available(), reason="torch.compile needs a C++ compiler")
def test_compiled_update_matches_reference(variant):
    """torch.compile of the single-source step (Inductor's kernels, Adam written as tensor ops) takes the
    reference path's steps; the optimizer state it writes is the one a checkpoint and ``opt.step()`` read."""
    ref, fast = _pair("fp32-fused", compile="on", **variant)
    assert fast.compile_update() and fast._step.compiled
    _assert_same_steps(ref, fast, 3)
    assert fast._step.compiled  # it did not fall back to eager


def test_failed_compile_falls_back_to_the_eager_step(monkeypatch):
    """auto: a compile that fails warns once and runs the eager step, which writes the same update; on: one line."""
    import softac.fast.compiled as compiled
    from softac.config import ConfigError

    monkeypatch.setattr(compiled, "COMPILE_OPTIONS", ({"_raise_error_for_testing": True},))
    ref, fast = _pair("fp32-fused")
    fast._step.compile(strict=False)
    buf = _buffer()
    with pytest.warns(UserWarning, match="running it eagerly"):
        m_fast = _updates(fast, buf, 2)
    assert not fast._step.compiled
    torch.testing.assert_close(m_fast[-1]["loss_q"], _updates(ref, buf, 2)[-1]["loss_q"], rtol=1e-4, atol=1e-5)
    _, strict = _pair("fp32-fused")
    strict._step.compile(strict=True)
    with pytest.raises(ConfigError, match="algo.compile=on: torch.compile failed"):
        strict.update(buf.sample())


@pytest.mark.skipif(not compiler_available(), reason="torch.compile needs a C++ compiler")
def test_compile_policy():
    """auto compiles only runs long enough to pay the compile back; off never; the eager default elsewhere."""
    from softac.fast import COMPILE_MIN_UPDATES

    auto = SACLearner(SACConfig(hidden_sizes=(8,)), SPACE, ACT)
    assert not auto.compile_update(COMPILE_MIN_UPDATES - 1) and not auto._step.compiled
    assert not auto.compile_update(None)
    assert auto.compile_update(COMPILE_MIN_UPDATES) and auto._step.compiled
    off = SACLearner(SACConfig(hidden_sizes=(8,), compile="off"), SPACE, ACT)
    assert not off.compile_update(10 ** 9)
    ref = SACLearner(SACConfig(hidden_sizes=(8,), precision="fp32", compile="on"), SPACE, ACT)
    assert not ref.compile_update(10 ** 9)  # the autograd reference path is never compiled


def test_fused_weight_grad_rows_match_two_passes():
    """One fused pass over stacked rows, weight gradients from rows :B only, gives the critic step's weight
    gradients and the frozen actor-step input gradients of two separate autograd passes."""
    torch.manual_seed(0)
    q = QEnsemble(FlatEncoder(SPACE, ("obs",)), ACT, (16, 16), n_critics=3)
    obs, a = _obs(8), torch.rand(8, ACT)
    a_pi = torch.rand(8, ACT, requires_grad=True)
    q_ref = q(obs, a)
    with frozen(q):
        q_pi_ref = q(obs, a_pi)
    (q_ref.square().sum() + q_pi_ref.sum()).backward()
    ref_w, ref_a = [p.grad.clone() for p in q.parameters()], a_pi.grad.clone()
    q.zero_grad(set_to_none=True)
    a_pi.grad = None
    q.use_fused(torch.float32)
    q_f, q_pi_f = q.q_and_policy_q(obs, a, a_pi)
    torch.testing.assert_close(q_f, q_ref.detach())
    (q_f.square().sum() + q_pi_f.sum()).backward()
    for p, g in zip(q.parameters(), ref_w):
        torch.testing.assert_close(p.grad, g, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(a_pi.grad, ref_a, rtol=1e-5, atol=1e-6)


def test_the_actor_update_order_matters():
    """after_critic and simultaneous are different algorithms: the actor's first step differs."""
    ref, _ = _pair("fp32")
    other, _ = _pair("fp32", actor_update="simultaneous")
    buf = _buffer()
    m_after, m_sim = _updates(ref, buf, 1), _updates(other, buf, 1)
    torch.testing.assert_close(m_after[0]["loss_q"], m_sim[0]["loss_q"])  # the same critic loss ...
    assert not torch.allclose(m_after[0]["loss_pi"], m_sim[0]["loss_pi"])  # ... but J_pi on other critics


def test_the_fast_step_only_for_flat_fused_nets():
    for precision in ("auto", "fp32-fused"):  # auto is bf16 or fp32-fused: fused either way
        assert SACLearner(SACConfig(hidden_sizes=(8,), precision=precision), SPACE, ACT).pure_step
    assert not SACLearner(SACConfig(hidden_sizes=(8,), precision="fp32"), SPACE, ACT).pure_step
    images = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (4, 36, 36), np.uint8)})
    assert not SACLearner(SACConfig(hidden_sizes=(8,), cnn_channels=(4, 4, 4), encoder_features=8), images,
                          ACT).pure_step  # an image encoder keeps autograd


def test_bf16_update_keeps_fp32_and_tracks_reference():
    ref, fast = _pair("bf16")
    init = copy.deepcopy(ref.critic.state_dict())
    buf = _buffer()
    m_ref, m_fast = _updates(ref, buf, 5), _updates(fast, buf, 5)
    for m in m_fast:
        assert all(v.dtype == torch.float32 for v in m.values()), m
    for a, b in zip(m_ref, m_fast):  # the same losses up to bf16 rounding of the matmuls
        torch.testing.assert_close(b["loss_q"], a["loss_q"], rtol=0.05, atol=0.02)
        torch.testing.assert_close(b["loss_pi"], a["loss_pi"], rtol=0.05, atol=0.02)
    for module in (fast.actor, fast.critic, fast.critic_target):
        assert all(p.dtype == torch.float32 for p in module.parameters())
    for opt in (fast.actor_opt, fast.critic_opt):
        for p in opt.param_groups[0]["params"]:
            assert p.grad is None or p.grad.dtype == torch.float32
            assert all(t.dtype == torch.float32 for t in opt.state[p].values())
    # the masters moved like the reference masters (Adam's first steps are ~lr in size)
    fast_critic = fast.critic.state_dict()
    for k, p_ref in ref.critic.state_dict().items():
        moved_ref, moved_fast = (p_ref - init[k]).flatten(), (fast_critic[k] - init[k]).flatten()
        assert torch.nn.functional.cosine_similarity(moved_ref, moved_fast, 0) > 0.9, k


def test_bf16_copies_follow_the_masters():
    """After optimizer steps, Polyak updates and a checkpoint load the fused forward is the forward of the
    current fp32 weights (to bf16 rounding), never of stale copies."""
    _, fast = _pair("bf16")
    buf = _buffer()
    obs, action = _obs(32), torch.rand(32, ACT) * 2 - 1

    def gap(module):
        with torch.no_grad():
            fused = module(obs, action)
            kernel, module.fused = module.fused, None
            plain = module(obs, action)
            module.fused = kernel
        return float((fused - plain).abs().max() / plain.abs().max().clamp_min(1e-3))

    _updates(fast, buf, 20)
    assert gap(fast.critic) < 0.03 and gap(fast.critic_target) < 0.03
    other, _ = _pair("fp32")
    fast.load_state_dict(other.state_dict())
    assert gap(fast.critic) < 0.03


def test_act_is_the_plain_fp32_policy():
    _, fast = _pair("bf16")
    _updates(fast, _buffer(), 2)
    obs = _obs(1)
    plain = copy.deepcopy(fast.actor).use_fused(None)
    torch.testing.assert_close(fast.act(obs, deterministic=True), plain.act(obs, deterministic=True), rtol=0, atol=0)


def test_optimizer_step_is_adam_step_and_bumps_versions():
    torch.manual_seed(0)
    a, b = nn.Linear(5, 3), nn.Linear(5, 3)
    b.load_state_dict(a.state_dict())
    oa, ob = adam(a.parameters(), 1e-2), adam(b.parameters(), 1e-2)
    for _ in range(4):
        x = torch.randn(4, 5)
        before = a.weight._version
        gradient_step(oa, a(x).pow(2).sum())
        assert a.weight._version > before
        ob.zero_grad()
        b(x).pow(2).sum().backward()
        ob.step()
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.equal(p, q)
    assert torch.equal(oa.state_dict()["state"][0]["step"], ob.state_dict()["state"][0]["step"])
    sgd = torch.optim.SGD(a.parameters(), lr=0.1)  # any other optimizer: opt.step(), versions bumped too
    a(torch.randn(2, 5)).sum().backward()
    before = a.weight._version
    optimizer_step(sgd)
    assert a.weight._version > before


def test_fused_rejects_unknown_activation():
    lin = nn.Linear(3, 2)
    with pytest.raises(ValueError, match="unknown activation 'swish'.*relu"):
        FusedMLP([lin.weight], [lin.bias], "swish")


def test_auto_precision_is_the_fast_path_for_this_device(monkeypatch):
    algo = SACLearner(SACConfig(hidden_sizes=(8,)), SPACE, ACT)
    expected = torch.bfloat16 if native_bf16("cpu") else torch.float32
    assert algo.actor.fused.dtype == expected and algo.critic.fused.dtype == expected
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    assert not native_bf16("cpu")
    assert SACLearner(SACConfig(hidden_sizes=(8,)), SPACE, ACT).critic.fused.dtype == torch.float32
    assert SACLearner(SACConfig(hidden_sizes=(8,), precision="fp32"), SPACE, ACT).critic.fused is None


def test_planned_updates_counts_gradient_steps_per_env_step():
    """update_every batches the updates without changing how many there are: gradient_steps per env step."""
    from softac.config import from_dict
    from softac.train.loop import planned_updates

    def planned(**algo):
        return planned_updates(from_dict({"algo": {"name": "sac", "learning_starts": 1000, **algo},
                                          "run": {"total_steps": 11000}}))

    assert planned() == 10000
    assert planned(update_every=2) == 10000
    assert planned(update_every=4, gradient_steps=2) == 20000
    assert planned(learning_starts=20000) == 0
