"""One registry of learners (softac.learners): each entry builds its config, learner and agent, and no other module
holds a table keyed by learner names. The scan parses with ``ast`` (milliseconds)."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import softac
import softac.config as C
from softac.agent import AGENTS, Agent
from softac.algos import ALGOS, make_algo
from softac.algos.contract import LearnerBase
from softac.fast import AUTO_FP32, HAND_WRITTEN, HandWritten
from softac.learners import LEARNERS, ByName, learner_entry, resolve

ROOT = Path(__file__).resolve().parents[1]
SPACE = gym.spaces.Dict({"obs": gym.spaces.Box(-1.0, 1.0, (3,), np.float32)})
SMALL = {"sac": {"hidden_sizes": (8,)}, "td3": {"hidden_sizes": (8,)}, "ppo": {"hidden_sizes": (8,)},
         "sarsa": {"bins": 3}}


@pytest.mark.parametrize("name", list(LEARNERS))
def test_each_entry_builds_its_config_learner_and_agent(name):
    entry = LEARNERS[name]
    cfg = C.from_dict({"algo": {"name": name, **SMALL.get(name, {})}}).algo
    assert type(cfg) is entry.schema_class is C.ALGO_CONFIGS[name] and cfg.name == name
    algo = make_algo(cfg, SPACE, 2)
    assert type(algo) is entry.learner_class is ALGOS[name] and isinstance(algo, LearnerBase)
    agent = entry.agent_class
    assert agent is AGENTS[name] is getattr(softac, entry.agent) and issubclass(agent, Agent)
    assert agent.algo_name == name
    fields = {f"algo.{f.name}" for f in dataclasses.fields(cfg)}
    assert entry.learning_rates and set(entry.learning_rates) <= fields, entry.learning_rates
    for part in (entry.step_class, entry.hand_written_class):
        assert part is None or issubclass(part, HandWritten)
    # A learner with a pure or hand-written step compiles it; one without keeps the default that compiles nothing.
    assert (type(algo).compile_update is not LearnerBase.compile_update) == entry.compiled_update
    assert name not in HAND_WRITTEN and (name in AUTO_FP32) == entry.auto_fp32
    assert set(entry.hand_written_variants) <= HAND_WRITTEN


def test_learners_and_agents_have_names_of_their_own():
    """``softac.SAC`` is the agent and ``softac.algos.SACLearner`` the learner it drives: no class name is both."""
    learners = {e.learner_class.__name__ for e in LEARNERS.values()}
    agents = {e.agent for e in LEARNERS.values()} | {c.__name__ for c in vars(softac).values() if isinstance(c, type)}
    assert not learners & agents, learners & agents
    import softac.algos as algos

    assert not {n for n in vars(algos) if n in agents}, "softac.algos holds an agent's name"


def test_every_learner_schema_is_registered():
    """A schema with its own ``algo.name`` that no entry names could never be built from a config."""
    schemas = {cls for cls in vars(C).values() if dataclasses.is_dataclass(cls) and isinstance(cls, type)
               and issubclass(cls, C.LearnerConfig) and cls.__dataclass_fields__["name"].default is not dataclasses.MISSING}
    assert schemas == {e.schema_class for e in LEARNERS.values()}


def test_an_unknown_learner_is_one_line_naming_the_valid_ones():
    with pytest.raises(C.ConfigError, match=r"^algo.name: unknown learner 'nope'; valid: ppo, sac, sarsa, td3$"):
        learner_entry("nope")
    with pytest.raises(C.ConfigError, match="unknown learner 'nope'"):
        C.from_dict({"algo": {"name": "nope"}})


def test_the_views_read_the_registry():
    assert list(C.ALGO_CONFIGS) == list(ALGOS) == list(AGENTS) == list(LEARNERS)
    assert C.ALGO_CONFIGS.get("nope") is None and "sac" in ALGOS and len(AGENTS) == len(LEARNERS)
    assert resolve("softac.config:SACConfig") is C.SACConfig
    assert isinstance(C.ALGO_CONFIGS, ByName)


def name_tables(tree: ast.AST, names) -> list[tuple[int, str]]:
    """Where ``tree`` writes a dict (or a ``dict(...)`` call) with two or more learner names among its keys."""
    found = []
    for node in ast.walk(tree):
        keys = []
        if isinstance(node, ast.Dict):
            keys = [k.value for k in node.keys if isinstance(k, ast.Constant)]
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict":
            keys = [k.arg for k in node.keywords]
        if len(set(keys) & set(names)) >= 2:
            found.append((node.lineno, ast.unparse(node)[:80]))
    return found


def test_no_other_module_holds_a_table_of_learner_names():
    # (The package only: a bench's comparison spec may label its rows by learner, which is data, not a table.)
    files = sorted((ROOT / "src" / "softac").rglob("*.py"))
    registry = ROOT / "src" / "softac" / "learners.py"
    assert len(files) > 80 and registry in files
    bad = [f"{p.relative_to(ROOT)}:{line}: {what}" for p in files if p != registry
           for line, what in name_tables(ast.parse(p.read_text(encoding="utf-8"), str(p)), LEARNERS)]
    assert not bad, "a table keyed by learner names outside softac.learners (add to its entry instead):\n" + "\n".join(bad)


def test_the_table_scan_sees_literals_and_dict_calls():
    tree = ast.parse('a = {"sac": 1, "td3": 2}\nb = dict(ppo=1, sarsa=2)\nc = {"sac": 1}\nd = {"x": 1, "y": 2}\n')
    assert [line for line, _ in name_tables(tree, LEARNERS)] == [1, 2]


def test_tqc_keeps_its_hand_written_update_and_crossq_the_pure_step():
    """Which update a SAC config runs: the pure step for SAC (whose hand-written gradients are gone), the
    hand-written one for TQC (its variant's gate), and the pure step for CrossQ, which only it runs, with TQC's
    critics too."""
    import gymnasium as gym
    import numpy as np

    from softac.algos.sac import SACLearner
    from softac.algos.sac_step import SACUpdate
    from softac.config import SACConfig
    from softac.fast.sac import HandWrittenSACUpdate

    space = gym.spaces.Dict({"obs": gym.spaces.Box(-1, 1, (3,), np.float32)})
    small = dict(hidden_sizes=(8, 8), batch_size=4, precision="fp32-fused")
    tqc = dict(critic="quantile", n_quantiles=5, top_quantiles_to_drop=1)
    kinds = {"sac": {}, "tqc": tqc, "crossq-tqc": dict(crossq=True, **tqc)}
    steps = {k: type(SACLearner(SACConfig(**small, **kw), space, 1)._step) for k, kw in kinds.items()}
    assert steps == {"sac": SACUpdate, "tqc": HandWrittenSACUpdate, "crossq-tqc": SACUpdate}
    # SAC's expected critics have no hand-written update left: asking for it still builds the pure step
    assert not HandWrittenSACUpdate.fits(SACLearner(SACConfig(**small), space, 1))
    from softac import fast

    fast.HAND_WRITTEN.add("sac")
    try:
        assert type(SACLearner(SACConfig(**small), space, 1)._step) is SACUpdate
    finally:
        fast.HAND_WRITTEN.discard("sac")
