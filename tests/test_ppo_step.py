"""PPO's single-source minibatch step (``softac.algos.ppo_step``), PPO's only fast step: from one seed it writes what
``PPOLearner``'s autograd update through the nets' modules writes, minibatch for minibatch (parameters, Adam's
moments and counts, metrics); value clipping changes what it writes; compiled it writes what it writes eagerly; a
checkpoint saved after it loads into the module path, whose next step is the same; and the registry runs it wherever
the nets are fused."""

from __future__ import annotations

import io

import gymnasium as gym
import numpy as np
import pytest
import torch

from softac import fast
from softac.algos.ppo import PPOLearner
from softac.algos.ppo_step import PPOUpdate
from softac.buffers.rollout import RolloutBatch
from softac.config import PPOConfig
from softac.learners import LEARNERS
from test_fast_path import _one_thread  # noqa: F401 (autouse fixture: 1 thread)

SPACE = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)})
ACT, B = 2, 16
SETTINGS = {"defaults": {},
            "tanh-vclip-entropy": {"tanh_mean": True, "clip_range_vf": 0.2, "ent_coef": 0.01},
            "no-grad-clip-tight-clip": {"max_grad_norm": None, "normalize_advantage": False, "clip_range": 0.05}}
UPDATES = {"single-source": PPOUpdate, "module": lambda ppo: None}


def _learner(update: str = "single-source", **kw) -> PPOLearner:
    """A PPO from seed 0 whose minibatch step is ``update``: the single-source step or ``_minibatch_step`` through
    the nets' modules (fp32-fused both)."""
    cfg = PPOConfig(**{"hidden_sizes": (16, 16), "precision": "fp32-fused", "lr": 3e-3, "compile": "off", **kw})
    torch.manual_seed(0)
    ppo = PPOLearner(cfg, SPACE, ACT)
    ppo._step = UPDATES[update](ppo)
    return ppo


def _minibatches(n: int = 4, seed: int = 0) -> list[RolloutBatch]:
    """Minibatches as a rollout of seed 0's PPO leaves them, with log pi_old and V_old moved off the current
    policy's and value's (by 0.3 and 0.5 std), so that some ratios leave the clip range and value clipping binds."""
    ppo, g = _learner("module"), torch.Generator().manual_seed(seed)
    out = []
    with torch.no_grad():
        for _ in range(n):
            obs, action = {"obs": torch.randn(B, 3, generator=g)}, torch.randn(B, ACT, generator=g)
            mean, log_std = ppo.actor.policy(obs)
            log_pi = (-0.5 * ((action - mean) / log_std.exp()) ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(-1)
            out.append(RolloutBatch(obs, action, log_pi + 0.3 * torch.randn(B, generator=g),
                                    ppo.value(obs) + 0.5 * torch.randn(B, generator=g),
                                    torch.randn(B, generator=g), torch.randn(B, generator=g)))
    return out


def _steps(ppo: PPOLearner, minibatches) -> list[dict[str, torch.Tensor]]:
    step = ppo._step if ppo._step is not None else ppo._minibatch_step
    return [step(mb) for mb in minibatches]


def _state(ppo: PPOLearner) -> dict[str, torch.Tensor]:
    """Every tensor a minibatch step writes: the policy's and the value net's parameters, Adam's moments and counts."""
    state = {f"actor.{k}": v for k, v in ppo.actor.policy.state_dict().items()}
    state |= {f"value.{k}": v for k, v in ppo.value.state_dict().items()}
    for i, s in ppo.opt.state_dict()["state"].items():
        state |= {f"opt.{i}.{k}": v for k, v in s.items()}
    return {k: v.detach().clone() for k, v in state.items()}


def _assert_same(a_steps, b_steps, a_state, b_state, rtol=1e-5, atol=1e-6):
    for a, b in zip(a_steps, b_steps):
        assert a.keys() == b.keys()
        for k in a:
            torch.testing.assert_close(b[k], a[k], rtol=rtol, atol=atol, msg=k)
    assert a_state.keys() == b_state.keys()
    for k in a_state:
        torch.testing.assert_close(b_state[k], a_state[k], rtol=rtol, atol=atol if "exp_avg_sq" not in k else 1e-9,
                                   msg=k)


@pytest.mark.parametrize("setting", list(SETTINGS))
def test_the_step_writes_what_the_module_path_writes(setting):
    """Four minibatch steps: the same metrics, parameters and Adam state (moments and counts, so that a checkpoint
    and a later ``opt.step()`` read the same) to fp32 rounding."""
    mbs = _minibatches()
    pure, ref = _learner("single-source", **SETTINGS[setting]), _learner("module", **SETTINGS[setting])
    a, b = _state(pure), _state(ref)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)  # the same weights, no Adam state yet
    m_pure, m_ref = _steps(pure, mbs), _steps(ref, mbs)
    assert any(m["clip_fraction"] > 0 for m in m_ref)  # the ratio clip was active in some rows
    s_pure = _state(pure)
    assert all(s_pure[f"opt.{i}.step"] == len(mbs) for i in range(len(pure.opt.param_groups[0]["params"])))
    _assert_same(m_ref, m_pure, _state(ref), s_pure)


def test_value_clipping_changes_the_step():
    """With algo.clip_range_vf the value loss is max(unclipped, clipped) (never less), and the value net moves
    otherwise than without it: the clip binds on these minibatches."""
    mbs = _minibatches()
    (first_off, *_), (first_on, *_) = (_steps(_learner(clip_range_vf=c), mbs[:1]) for c in (None, 0.2))
    assert first_on["loss_v"] > first_off["loss_v"]
    torch.testing.assert_close(first_on["loss_pi"], first_off["loss_pi"])  # the policy's loss does not see it
    off, on = _learner(clip_range_vf=None), _learner(clip_range_vf=0.2)
    for ppo in (off, on):
        _steps(ppo, mbs)
    assert not torch.allclose(on.value.net[0].weight, off.value.net[0].weight, rtol=1e-4, atol=1e-6)


def test_a_checkpoint_after_the_step_loads_into_the_module_path():
    """The step writes the modules' own parameters and torch's Adam state: a saved state dict loads into a PPO on
    the module path tensor for tensor, and the next step (``opt.step()`` on the loaded state there) is the same."""
    mbs = _minibatches(4)
    pure, module = _learner("single-source"), _learner("module")
    _steps(pure, mbs[:3])
    saved = io.BytesIO()
    torch.save(pure.state_dict(), saved)  # as a checkpoint is (a live state dict shares Adam's tensors)
    saved.seek(0)
    module.load_state_dict(torch.load(saved, weights_only=True))
    a, b = _state(pure), _state(module)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    _assert_same(_steps(module, mbs[3:]), _steps(pure, mbs[3:]), _state(module), _state(pure))
    assert int(pure.opt.state_dict()["state"][0]["step"]) == 4


def test_eager_and_compiled_are_one_step():
    """Compiled (forward, backward, the gradient-norm clip and Adam in one graph) the step writes what it writes
    eagerly, and a new learning rate reaches it as an input."""
    if not fast.compiler_available():
        pytest.skip("torch.compile needs a C++ compiler")
    mbs = _minibatches()
    eager, compiled = (_learner(compile=c, **SETTINGS["tanh-vclip-entropy"]) for c in ("off", "on"))
    assert compiled.compile_update() and compiled._step.compiled
    runs = []
    for ppo in (eager, compiled):
        steps = _steps(ppo, mbs[:2])
        ppo.opt.param_groups[0]["lr"] = 1e-3  # as softac.schedules sets it
        runs.append(steps + _steps(ppo, mbs[2:]))
    assert compiled._step.compiled  # it did not fall back to eager
    _assert_same(*runs, _state(eager), _state(compiled))


def test_the_registry_runs_the_step_wherever_the_nets_are_fused():
    """The single-source step is PPO's one fast step (its gate passed, the hand-written one is gone): the fused
    nets take it in fp32 and bf16; the plain fp32 modules take ``_minibatch_step``."""
    entry = LEARNERS["ppo"]
    assert entry.step_class is PPOUpdate and entry.hand_written is None and "ppo" not in fast.HAND_WRITTEN
    build = lambda **kw: PPOLearner(PPOConfig(hidden_sizes=(8,), **kw), SPACE, ACT)._step
    assert type(build()) is PPOUpdate and type(build(precision="bf16")) is PPOUpdate
    assert build(precision="fp32") is None
