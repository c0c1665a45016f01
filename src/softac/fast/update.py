"""What every hand-written update is: pure steps over a learner's tensors, and the test of whether its nets fit."""

from __future__ import annotations

from softac.fast.adam import is_plain_fused_adam
from softac.fast.compiled import COMPILE_MIN_UPDATES, CompiledStep
from softac.nets import FlatEncoder


class HandWritten:
    """A learner's update with hand-written gradients.

    Its work is done by pure functions ``step(spec, params..., batch tensors)`` (``spec``: a frozen dataclass of
    the Python constants the step specialises on; the tensors are written in place), each wrapped in a
    ``CompiledStep``; the subclass hands them the learner's master weights, Adam state and encoded batch.
    ``fits(learner)`` says whether the learner's nets and optimizers are ones it computes; ``min_updates`` is how
    many calls pay back a compile (``algo.compile: auto``).
    """

    steps: tuple[CompiledStep, ...] = ()
    min_updates: int = COMPILE_MIN_UPDATES

    @classmethod
    def fits(cls, learner) -> bool:
        raise NotImplementedError

    @property
    def compiled(self) -> bool:
        return bool(self.steps) and all(s.compiled for s in self.steps)

    def compile(self, strict: bool = False) -> None:
        for s in self.steps:
            s.compile(strict)


def fused_nets_fit(nets_and_opts, extra_opts=()) -> bool:
    """Whether every ``(net, optimizer)`` fits a hand-written update: a fused MLP over a flat encoder, whose
    optimizer is a plain fused Adam over exactly its master weights (and ``extra_opts`` plain fused Adams)."""
    ids = lambda ps: {id(p) for p in ps}
    for net, opt in nets_and_opts:
        if net.fused is None or not isinstance(net.encoder, FlatEncoder):
            return False
        if ids(p for g in opt.param_groups for p in g["params"]) != ids(net.fused._masters):
            return False
    return all(is_plain_fused_adam(o) for o in [*(o for _, o in nets_and_opts), *extra_opts])
