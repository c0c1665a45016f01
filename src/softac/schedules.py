"""Schedules: settings that move over a run, each a pure function of the run's progress.

Progress is ``p = env step / run.total_steps``, in [0, 1]. A schedule is a shape ``s(p)`` that goes from 0 at the
first step to 1 at the last, and the setting is ``start + (end - start) s(p)``:

    constant   s(p) = 0                       the start value throughout
    linear     s(p) = p                       RL Zoo's ``lin_<value>`` (SB3's ``get_linear_fn``)
    cosine     s(p) = (1 - cos(pi p)) / 2     SGDR's annealing without restarts (Loshchilov & Hutter 2017)

A learning rate goes from its setting (``algo.lr_actor``, ...) to ``algo.lr_floor`` times it; the exploration
setting (SAC's target entropy, TD3's noise sigma) from its own setting to ``algo.exploration_end``. The value
depends on the step alone, which the checkpoint holds, so a resumed run continues the schedule exactly.
"""

from __future__ import annotations

import math
from typing import Callable

SCHEDULES = ("constant", "linear", "cosine")


def progress(step: int, total_steps: int) -> float:
    """The run's progress ``step / total_steps``, kept within [0, 1]."""
    return min(max(step / total_steps, 0.0), 1.0)


def shape(kind: str, p: float) -> float:
    """``s(p)``: 0 at the start of the run, 1 at its end (constant: 0 throughout)."""
    p = min(max(p, 0.0), 1.0)
    if kind == "constant":
        return 0.0
    if kind == "linear":
        return p
    if kind == "cosine":
        return (1.0 - math.cos(math.pi * p)) / 2.0
    raise ValueError(f"unknown schedule {kind!r}; valid: {', '.join(SCHEDULES)}")


def value(kind: str, start: float, end: float, p: float) -> float:
    """The setting at progress ``p``: ``start + (end - start) s(p)``."""
    return start + (end - start) * shape(kind, p)


def lr_factor(kind: str, floor: float, p: float) -> float:
    """The learning rate at progress ``p`` as a fraction of the initial one: from 1 down to ``floor``."""
    return value(kind, 1.0, floor, p)


class LearnerSchedules:
    """What one learner's schedules set: the learning rate of each of its Adams (``optimizers``: name ->
    ``(optimizer, initial lr)``) and its exploration setting (``exploration``: ``(name, start, end, set)``, or None).

    ``at(p)`` writes the values for progress ``p``: each optimizer's ``param_groups[...]["lr"]`` (which the reference
    update's ``Adam.step`` and the hand-written updates read once per call) and ``set(value)``; ``values`` holds
    them by name for the training log. ``active`` is false where nothing moves: the loop then never calls ``at``.
    """

    def __init__(self, lr_schedule: str, lr_floor: float, optimizers: dict, exploration_schedule: str = "constant",
                 exploration: tuple[str, float, float, Callable[[float], None]] | None = None):
        self.lr_schedule, self.lr_floor = lr_schedule, lr_floor
        self.optimizers = {name: (opt, lr) for name, (opt, lr) in optimizers.items() if opt is not None}
        self.exploration_schedule = exploration_schedule
        self.exploration = exploration if exploration_schedule != "constant" else None
        self.active = lr_schedule != "constant" or self.exploration is not None
        self.values: dict[str, float] = {}

    def at(self, p: float) -> None:
        if self.lr_schedule != "constant":
            factor = lr_factor(self.lr_schedule, self.lr_floor, p)
            for name, (opt, lr) in self.optimizers.items():
                self.values[name] = lr * factor
                for group in opt.param_groups:
                    group["lr"] = lr * factor
        if self.exploration is not None:
            name, start, end, set_value = self.exploration
            self.values[name] = value(self.exploration_schedule, start, end, p)
            set_value(self.values[name])
