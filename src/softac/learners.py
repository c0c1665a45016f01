"""The learners softac knows, one entry each: its ``algo.name``, its config schema, its learner class, its agent
class and how its update runs fast. Everything that goes from a learner's name to one of these reads it here (the
``algo`` section's schema, ``make_algo``, the agent classes, the fast path, ``softac keys``, SB3's
``learning_rate``), so adding a learner is one entry.

Each part is named by its import path (``module:attribute``, as Gymnasium's registry names an env's entry point)
and imported when first asked for: the registry imports nothing of softac but the schema engine, so the schemas below
it and the learners and agents above it all read the same table without an import cycle.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

from softac.schema import ConfigError


def resolve(path: str):
    """``"package.module:Name"`` -> that object (its module imported if it is not yet)."""
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class LearnerEntry:
    """One learner. The paths are ``module:attribute``; ``*_class`` imports what they name."""

    name: str
    """``algo.name``."""
    schema: str
    """Its config schema (the ``algo`` section's dataclass)."""
    learner: str
    """Its learner class (softac.algos.contract.Learner): nets, optimisers, act, update."""
    agent: str
    """Its SB3-style agent class, by name in ``softac.agent`` (and ``softac``): ``softac.SAC``."""
    learning_rates: tuple[str, ...]
    """The keys SB3's ``learning_rate`` sets (every learning rate of the learner)."""
    step: str | None = None
    """Its pure step over ``softac.losses`` (gradients from autograd, eager or compiled whole), where it has one."""
    hand_written: str | None = None
    """Its update with hand-written gradients (``softac.fast``), where it has one."""
    hand_written_variants: tuple[str, ...] = ()
    """Variants of it (:func:`variant`) whose default is the hand-written update: where the variant's single-source
    step has not passed its gate (BENCHMARKS.md). A learner with no pure step runs its hand-written update always."""
    auto_fp32: bool = False
    """Whether its ``algo.precision: auto`` is fp32-fused wherever it runs (``softac.fast.resolve_precision``)."""

    @property
    def compiled_update(self) -> bool:
        """Whether it has an update that ``algo.compile`` compiles (a pure or a hand-written step)."""
        return self.step is not None or self.hand_written is not None

    @property
    def schema_class(self) -> type:
        return resolve(self.schema)

    @property
    def learner_class(self) -> type:
        return resolve(self.learner)

    @property
    def agent_class(self) -> type:
        return resolve(f"softac.agent:{self.agent}")

    @property
    def step_class(self) -> type | None:
        return None if self.step is None else resolve(self.step)

    @property
    def hand_written_class(self) -> type | None:
        return None if self.hand_written is None else resolve(self.hand_written)


LEARNERS: dict[str, LearnerEntry] = {e.name: e for e in (
    LearnerEntry("sac", "softac.config:SACConfig", "softac.algos.sac:SACLearner", "SAC",
                 ("algo.lr_actor", "algo.lr_critic", "algo.lr_alpha"),
                 step="softac.algos.sac_step:SACUpdate", hand_written="softac.fast.sac:HandWrittenSACUpdate",
                 # TQC's single-source step stays > 3 % behind the hand-written update at 2 threads in the whole loop
                 # (bench/gate_inprocess.py, both in one run: 0.965 and 0.966 at 2 threads, 0.982 and 0.973 at 1,
                 # with J_Z's custom op), so TQC keeps the hand-written one (BENCHMARKS.md says why).
                 hand_written_variants=("tqc",)),
    LearnerEntry("td3", "softac.config:TD3Config", "softac.algos.td3:TD3Learner", "TD3",
                 ("algo.lr_actor", "algo.lr_critic"), step="softac.algos.td3_step:TD3Update"),
    # PPO's rollout computes the stored log pi_old(a|s) with the plain fp32 layers, and its update's log pi(a|s)
    # must agree with it to fp32 rounding (so that the first epoch's ratios are 1), which bf16 matmuls would not.
    # Its single-source minibatch step passed its gate in one process (bench/gate_inprocess.py: 0.987 at 2 threads,
    # 1.009 at 1), so the hand-written one is gone.
    LearnerEntry("ppo", "softac.config:PPOConfig", "softac.algos.ppo:PPOLearner", "PPO", ("algo.lr",),
                 step="softac.algos.ppo_step:PPOUpdate", auto_fp32=True),
    LearnerEntry("sarsa", "softac.config:SARSAConfig", "softac.algos.sarsa:SARSALearner", "SARSA", ("algo.lr",)),
)}


def variant(cfg) -> str:
    """The name the fast path knows a learner config by: ``algo.name``, or ``tqc`` for SAC with TQC's quantile
    critics (and no CrossQ, which only the pure step runs)."""
    if cfg.name == "sac" and getattr(cfg, "critic", None) == "quantile" and not getattr(cfg, "crossq", False):
        return "tqc"
    return cfg.name


def learner_entry(name: str) -> LearnerEntry:
    """The entry of ``algo.name`` ``name``; an unknown name is a one-line error listing the valid ones."""
    entry = LEARNERS.get(name) if isinstance(name, str) else None
    if entry is None:
        raise ConfigError(f"algo.name: unknown learner {name!r}; valid: {', '.join(sorted(LEARNERS))}")
    return entry


class ByName(Mapping):
    """A read-only view ``name -> part`` of every entry (``attr``: ``schema_class``, ``learner_class``, ...),
    each part imported when it is read: ``softac.config.ALGO_CONFIGS``, ``softac.algos.ALGOS``,
    ``softac.agent.AGENTS``."""

    def __init__(self, attr: str):
        self._attr = attr

    def __getitem__(self, name: str):
        return getattr(LEARNERS[name], self._attr)

    def __iter__(self) -> Iterator[str]:
        return iter(LEARNERS)

    def __len__(self) -> int:
        return len(LEARNERS)

    def __repr__(self) -> str:
        return f"ByName({self._attr!r}: {', '.join(LEARNERS)})"


__all__ = ["LEARNERS", "ByName", "LearnerEntry", "learner_entry", "resolve"]
