"""CrossQ through the single-source step (``softac.algos.sac_step``): from one seed it writes what the module path
(``SACLearner.update`` through the critics' modules) writes, update for update, across the batch-renormalisation
warm-up and with the actor's step delayed; compiled it writes what it writes eagerly, one graph per variant."""

from __future__ import annotations

import io

import pytest
import torch

from softac.algos.sac import SACLearner
from softac.algos.sac_step import SACUpdate
from softac.config import SACConfig
from softac.nets.heads import EnsembleBatchRenorm

from test_fast_path import ACT, SPACE, _buffer, _one_thread  # noqa: F401 (autouse fixture)


def _learner(pure: bool, **kw) -> SACLearner:
    cfg = {"hidden_sizes": (16, 16), "batch_size": 32, "crossq": True, "batch_renorm_warmup": 2, "policy_delay": 3,
           "adam_beta1": 0.5, "precision": "fp32-fused", "compile": "off", **kw}
    torch.manual_seed(0)
    sac = SACLearner(SACConfig(**cfg), SPACE, ACT)
    assert isinstance(sac._step, SACUpdate) and sac.pure_step
    sac.pure_step = pure  # False: the same learner's update through the nets' modules
    return sac


def _state(sac: SACLearner) -> dict[str, torch.Tensor]:
    """Every tensor the update writes: weights, running statistics and counts, Adam's moments, alpha."""
    state = {f"critic.{k}": v for k, v in sac.critic.state_dict().items()}
    state |= {f"actor.{k}": v for k, v in sac.actor.state_dict().items()}
    for name, opt in (("critic_opt", sac.critic_opt), ("actor_opt", sac.actor_opt), ("alpha_opt", sac.alpha_opt)):
        for i, s in opt.state_dict()["state"].items():
            state |= {f"{name}.{i}.{k}": v for k, v in s.items()}
    return {k: v.detach().clone() for k, v in (state | {"log_alpha": sac.log_alpha}).items()}


def _updates(sac: SACLearner, n: int, seed: int = 1) -> list[dict[str, torch.Tensor]]:
    buf = _buffer()
    torch.manual_seed(seed)
    return [sac.update(buf.sample()) for _ in range(n)]


@pytest.mark.parametrize("kw", [{}, {"critic": "quantile", "n_quantiles": 5, "top_quantiles_to_drop": 1},
                                {"actor_update": "simultaneous", "aggregation": "min"}, {"precision": "bf16"}],
                         ids=["sac", "tqc", "simultaneous", "bf16"])
def test_the_step_writes_what_the_module_path_writes(kw):
    """7 updates, policy_delay 3 (the actor steps at the 3rd and 6th), warm-up 2 (plain batch normalisation in the
    first two joint passes, renormalised after): the same losses, weights, running statistics, counts, Adam state
    and alpha."""
    pure, module = _learner(True, **kw), _learner(False, **kw)
    assert pure.critic.matmul_dtype == (torch.bfloat16 if kw.get("precision") == "bf16" else torch.float32)
    first = _state(pure)
    for i, (m_pure, m_module) in enumerate(zip(_updates(pure, 7), _updates(module, 7))):
        assert set(m_pure) == set(m_module), i
        for k in m_module:
            torch.testing.assert_close(m_pure[k], m_module[k], rtol=1e-5, atol=1e-6, msg=f"update {i + 1}: {k}")
    assert pure.critic_steps == module.critic_steps == 7
    assert set(pure._actor_metrics) == set(module._actor_metrics) == {"loss_pi", "entropy", "loss_alpha"}
    a, b = _state(pure), _state(module)
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6, msg=k)
    moved = [k for k in first if not torch.equal(a[k], first[k])]
    assert moved == list(first), "a tensor never moved: the comparison would prove nothing for it"
    assert [int(m.steps) for m in pure.critic.net if isinstance(m, EnsembleBatchRenorm)] == [7, 7, 7]
    assert int(a["critic_opt.0.step"]) == 7 and int(a["actor_opt.0.step"]) == 2


def test_the_renormalisation_starts_after_the_warm_up_inside_the_step():
    """The warm-up is the count's, read as a tensor: with warm-up 2, the third joint pass renormalises. A step that
    ignored the count (always or never renormalising) would diverge from the module path there."""
    never, always = _learner(True, batch_renorm_warmup=10**6), _learner(True, batch_renorm_warmup=0)
    pure = _learner(True)
    m, m_never, m_always = _updates(pure, 3), _updates(never, 3), _updates(always, 3)
    torch.testing.assert_close(m[0]["loss_q"], m_never[0]["loss_q"])
    assert not torch.equal(m[0]["loss_q"], m_always[0]["loss_q"])  # renormalised from the first pass
    assert not torch.allclose(m[2]["loss_q"], m_never[2]["loss_q"], rtol=1e-6, atol=0)


def test_checkpoints_are_the_module_path_s():
    """The step writes the critic modules' own parameters and buffers: a state dict the step's learner saves loads
    into the module path's, tensor for tensor, and the next update (the critics' alone, then the actor's) is the
    same on both."""
    pure, module = _learner(True), _learner(False)
    _updates(pure, 4)
    saved = io.BytesIO()
    torch.save(pure.state_dict(), saved)  # as a checkpoint is (a live state dict shares Adam's tensors)
    saved.seek(0)
    module.load_state_dict(torch.load(saved, weights_only=True))
    a, b = _state(pure), _state(module)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert module.critic_steps == 4 and module._actor_metrics.keys() == pure._actor_metrics.keys()
    (m_pure,), (m_module,) = _updates(pure, 1, seed=3), _updates(module, 1, seed=3)
    for k in m_module:
        torch.testing.assert_close(m_pure[k], m_module[k], rtol=1e-5, atol=1e-6, msg=k)
    a, b = _state(pure), _state(module)
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6, msg=k)


def test_compiled_crossq_is_the_eager_step():
    """Compiled, the full step and the critics' step (policy_delay 2) each compile once and write what the eager
    step writes."""
    from softac.fast import compiler_available

    if not compiler_available():
        pytest.skip("torch.compile needs a C++ compiler")
    kw = {"hidden_sizes": (8,), "batch_size": 16, "policy_delay": 2, "critic": "quantile", "n_quantiles": 3,
              "top_quantiles_to_drop": 1}
    eager, compiled = _learner(True, **kw), _learner(True, **{**kw, "compile": "on"})
    assert compiled.compile_update()
    from torch._dynamo.utils import counters

    for m_eager, m_compiled in zip(_updates(eager, 4), _updates(compiled, 4)):
        for k in m_eager:
            torch.testing.assert_close(m_compiled[k], m_eager[k], rtol=1e-5, atol=1e-6, msg=k)
    assert compiled._step.compiled  # neither step fell back to eager
    a, b = _state(eager), _state(compiled)
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=1e-5, atol=1e-6, msg=k)
    graphs = counters["stats"]["unique_graphs"]
    assert graphs >= 2
    _updates(compiled, 2)
    assert counters["stats"]["unique_graphs"] == graphs  # each variant compiled once: no recompiles
