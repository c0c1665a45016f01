"""One learner contract (softac.algos.contract.Learner): every learner keeps it, and the code that drives learners
reads its members only, never probing one with getattr / hasattr. The scans parse with ``ast`` (milliseconds)."""

from __future__ import annotations

import ast
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from softac.algos import make_algo
from softac.algos.contract import Learner, LearnerBase
from softac.config import PPOConfig, SACConfig, SARSAConfig, TD3Config

SRC = Path(__file__).resolve().parents[1] / "src" / "softac"
SPACE = gym.spaces.Dict({"obs": gym.spaces.Box(-1.0, 1.0, (3,), np.float32)})
MEMBERS = {name for cls in Learner.__mro__ if cls is not object
           for name in (*vars(cls), *getattr(cls, "__annotations__", {}))} - {n for n in dir(object)}
# The modules that drive a learner they were handed: the loop, checkpoints, evaluation, export, loading, the agent.
HELD = {"algo", "self.algo", "learner", "self.learner"}  # the names a driver holds its learner by
DRIVERS = [SRC / "train" / "loop.py", SRC / "train" / "evaluate.py", SRC / "train" / "checkpoint.py",
           *(SRC / f"{m}.py" for m in ("export", "policy", "agent", "cli", "inspect", "probe", "final_tests",
                                        "video", "threads"))]


@pytest.mark.parametrize("cfg", [SACConfig(hidden_sizes=(8,)), TD3Config(hidden_sizes=(8,)),
                                 PPOConfig(hidden_sizes=(8,)), SARSAConfig(bins=3)], ids=lambda c: c.name)
def test_every_learner_keeps_the_contract(cfg):
    algo = make_algo(cfg, SPACE, 2)
    assert isinstance(algo, LearnerBase) and isinstance(algo, Learner)
    for name in ("off_policy", "schedules", "replay_sequences", "reset_every"):
        getattr(algo, name)  # a declared member, with its default where the learner has none of its own
    assert algo.summary() is None or isinstance(algo.summary(), str)
    assert algo.read_keys() in (None, ("obs",))
    assert isinstance(algo.compile_update(0), bool)


def test_the_defaults_are_the_plain_off_policy_learner():
    base = LearnerBase()
    assert (base.off_policy, base.schedules, base.replay_sequences, base.reset_every) == (True, None, None, 0)
    assert base.observe(None) is None and base.summary() is None and base.read_keys() is None
    assert base.compile_update(10 ** 6) is False
    with pytest.raises(NotImplementedError, match="algo.reset_every"):
        base.reset_networks()
    with pytest.raises(NotImplementedError, match="observe"):
        base.update(None)


def probes(tree: ast.AST) -> list[tuple[int, str]]:
    """``getattr(L, ...)`` / ``hasattr(L, ...)`` on a learner ``L``."""
    return [(node.lineno, ast.unparse(node)) for node in ast.walk(tree)
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("getattr", "hasattr")
            and node.args and ast.unparse(node.args[0]) in HELD]


def members_read(tree: ast.AST) -> set[str]:
    """The attributes read on a learner (``algo.act``, ``self.algo.state_dict``)."""
    return {node.attr for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and ast.unparse(node.value) in HELD}


def test_drivers_read_the_contract_and_probe_nothing():
    bad, outside = [], []
    for path in DRIVERS:
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        bad += [f"{path.relative_to(SRC)}:{line}: {what}" for line, what in probes(tree)]
        outside += [f"{path.relative_to(SRC)}: {name}" for name in sorted(members_read(tree) - MEMBERS)]
    assert not bad, "a learner probed instead of read (declare the member in softac.algos.contract):\n" + "\n".join(bad)
    assert not outside, "members of a learner that its contract does not declare:\n" + "\n".join(outside)


def test_the_scans_see_a_probe_and_an_undeclared_member():
    tree = ast.parse("getattr(self.algo, 'observe', None)\nhasattr(algo, 'summary')\nalgo.act(x)\nalgo.critic_opt\n"
                     "getattr(env, 'spec')\n")
    assert [line for line, _ in probes(tree)] == [1, 2]
    assert members_read(tree) - MEMBERS == {"critic_opt"}
