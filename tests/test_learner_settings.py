"""The settings every neural learner has are declared once, and the learners reach the fast path through one seam.

- SAC, TD3 and PPO take gamma, batch size, layers, keys, CNN, precision and compile from one base: the same
  type, range and docstring, and the same default except where a learner's own default is pinned below;
- ``auto`` precision resolves per learner in one place (SAC, TD3: bf16 where native, else fp32-fused; PPO:
  fp32-fused);
- TD3 and PPO build the CNN their config names;
- ``algos/sac.py``, ``td3.py``, ``ppo.py`` import nothing from each other, and reach the fast path only as
  ``softac.fast``.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import subprocess
import sys
import typing
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import softac.algos
from softac.algos import PPOLearner, SACLearner, TD3Learner
from softac.config import (ALGO_CONFIGS, ConfigError, LearnerConfig, NeuralLearnerConfig, OffPolicyConfig, PPOConfig,
                           SACConfig, SARSAConfig, TD3Config, field_docs, load_config)
from softac.nets.cnn import NatureCNN

NEURAL = {"sac": SACConfig, "td3": TD3Config, "ppo": PPOConfig}
# The only shared settings whose default a learner changes: TD3's paper's learning rates and warm-up,
# PPO's SB3 defaults (minibatches of 64, [64, 64] tanh nets).
OWN_DEFAULTS = {("td3", "lr_actor"): 1e-3, ("td3", "lr_critic"): 1e-3, ("td3", "learning_starts"): 10000,
                ("ppo", "batch_size"): 64, ("ppo", "hidden_sizes"): (64, 64), ("ppo", "activation"): "tanh"}
IMAGES = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (4, 36, 36), np.uint8),
                          "state": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)})
STATE = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)})


def _default(f: dataclasses.Field):
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def test_every_neural_learner_has_the_shared_settings_with_one_default_each():
    assert {"gamma", "batch_size", "hidden_sizes", "activation", "actor_keys", "critic_keys", "cnn_channels",
            "encoder_features", "frames_centred", "precision", "compile"} <= {f.name for f in dataclasses.fields(
                NeuralLearnerConfig)}
    differing = {}
    for cls in (*NEURAL.values(), OffPolicyConfig):
        base = cls.__mro__[1]  # OffPolicyConfig for SAC and TD3, NeuralLearnerConfig for PPO and OffPolicyConfig
        fields, hints, docs = {f.name: f for f in dataclasses.fields(cls)}, typing.get_type_hints(cls), field_docs(cls)
        base_hints, base_docs = typing.get_type_hints(base), field_docs(base)
        for f in dataclasses.fields(base):
            if f.name == "name":
                continue
            # one type, one range, one docstring: the base's
            assert hints[f.name] == base_hints[f.name] and fields[f.name].metadata == f.metadata, (cls, f.name)
            assert docs[f.name] == base_docs[f.name] != "", (cls, f.name)
            if _default(fields[f.name]) != _default(f):
                differing[(getattr(cls, "name", cls.__name__), f.name)] = _default(fields[f.name])
    assert differing == OWN_DEFAULTS
    assert all(ALGO_CONFIGS[name] is cls and issubclass(cls, NeuralLearnerConfig) for name, cls in NEURAL.items())
    assert all(cls().precision == "auto" and cls().compile == "auto" for cls in NEURAL.values())


def test_a_learner_changes_a_shared_default_only_through_own_default():
    """In the learners' own class bodies a shared setting appears only as ``own_default(...)``, with no docstring of
    its own, so its type, range and documentation stay the base's."""
    for cls in (SACConfig, TD3Config, PPOConfig, SARSAConfig):
        shared = {f.name for b in cls.__mro__[1:] if dataclasses.is_dataclass(b) for f in dataclasses.fields(b)}
        body = ast.parse(inspect.getsource(cls)).body[0].body
        for node, nxt in zip(body, body[1:] + [None]):
            if not isinstance(node, ast.AnnAssign) or node.target.id not in shared or node.target.id == "name":
                continue
            assert isinstance(node.value, ast.Call) and node.value.func.id == "own_default", node.target.id
            assert not (isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)), node.target.id


def test_sarsa_has_the_discount_and_none_of_the_network_settings():
    assert issubclass(SARSAConfig, LearnerConfig) and not issubclass(SARSAConfig, NeuralLearnerConfig)
    assert SARSAConfig().gamma == 0.99
    switched = load_config("pendulum", ["algo.batch_size=512", "algo.precision=fp32", "algo.gamma=0.9", "algo=sarsa"])
    assert switched.algo.gamma == 0.9 and not hasattr(switched.algo, "batch_size")


def test_switching_learner_keeps_the_shared_settings():
    """A SAC preset's precision, CNN and compile settings are TD3's and PPO's too now (TD3 refused auto before)."""
    over = ["algo.precision=auto", "algo.cnn_channels=[8,8,8]", "algo.encoder_features=32", "algo.compile=off"]
    for name in ("td3", "ppo"):
        a = load_config("pendulum", [*over, f"algo={name}"]).algo
        assert (a.name, a.precision, a.cnn_channels, a.encoder_features, a.compile) == \
            (name, "auto", (8, 8, 8), 32, "off")


def _fused_dtypes(algo):
    nets = (algo.actor, algo.critic) if not isinstance(algo, PPOLearner) else (algo.actor.policy, algo.value)
    return {n.fused.dtype for n in nets}


@pytest.mark.parametrize("native", [True, False], ids=["bf16-cpu", "no-bf16-cpu"])
def test_auto_precision_resolves_per_learner(monkeypatch, native):
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: native, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: native, raising=False)
    monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: True)
    fast = torch.bfloat16 if native else torch.float32
    assert _fused_dtypes(SACLearner(SACConfig(hidden_sizes=(8,)), STATE, 1)) == {fast}
    assert _fused_dtypes(TD3Learner(TD3Config(hidden_sizes=(8,)), STATE, 1)) == {fast}
    ppo = PPOLearner(PPOConfig(hidden_sizes=(8,)), STATE, 1)
    assert _fused_dtypes(ppo) == {torch.float32} and ppo._step is not None  # always PPO's fp32 step


def _cnns(module) -> list[NatureCNN]:
    return [m for m in module.modules() if isinstance(m, NatureCNN)]


@pytest.mark.parametrize("name", ["td3", "ppo"])
def test_td3_and_ppo_build_the_cnn_their_config_names(name):
    cfg = NEURAL[name](hidden_sizes=(8,), cnn_channels=(4, 6, 10), encoder_features=12, frames_centred=True)
    algo = softac.algos.make_algo(cfg, IMAGES, 2)
    nets = (algo.actor, algo.critic) if name == "td3" else (algo.actor.policy, algo.value)
    for net in nets:
        (cnn,) = _cnns(net)
        assert [c.out_channels for c in cnn.convs if isinstance(c, torch.nn.Conv2d)] == [4, 6, 10]
        assert cnn.out_dim == 12 and cnn.centred
        assert net.encoder.out_dim == 12 + 3  # the CNN's features and the 3 state numbers
    with pytest.raises(ConfigError, match="algo.frames_centred=true .* no network reads an image"):
        softac.algos.make_algo(NEURAL[name](frames_centred=True), STATE, 2)


def _imports(path: Path) -> set[str]:
    """Every module a file imports, at any depth (``from a import b`` gives ``a`` and ``a.b``)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    return names


def test_the_learners_import_nothing_from_each_other_and_only_the_fast_interface():
    algos = Path(softac.algos.__file__).parent
    learners = {"sac", "td3", "ppo"}
    for name in learners:
        imports = _imports(algos / f"{name}.py")
        others = {m for m in imports for o in learners - {name} if m == f"softac.algos.{o}"
                  or m.startswith(f"softac.algos.{o}.") or m.startswith(f"softac.algos.{o}_")}
        assert not others, (name, others)
        assert {m for m in imports if m.startswith("softac.fast")} == {"softac.fast"}, name


def test_keys_prints_every_learner_setting_with_its_docstring():
    out = subprocess.run([sys.executable, "-m", "softac.cli", "keys"], capture_output=True, text=True, check=True).stdout
    sections = {}
    for block in out.split("\n["):
        title, *lines = block.lstrip("[").splitlines()
        sections[title.rstrip("]")] = lines
    for name, cls in ALGO_CONFIGS.items():
        lines = sections[f"algo ({name})"]
        for f in dataclasses.fields(cls):
            (i,) = [i for i, line in enumerate(lines) if line.startswith(f"  algo.{f.name} = ")]
            assert lines[i + 1].strip(), (name, f.name)  # the docstring line under it
