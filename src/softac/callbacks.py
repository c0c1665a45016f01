"""Callbacks: the user's code at the training loop's events, as Stable-Baselines3 users know them.

A callback subclasses :class:`Callback` and overrides the events it needs; each gets the
:class:`~softac.train.loop.Trainer` (``trainer.step``, ``trainer.algo``, ``trainer.evals``, ``trainer.run_dir``,
...). An event that returns ``False`` stops the run after the current step: it then writes its checkpoint
and final evaluation as a finished run does, and ``softac train --resume`` (or ``agent.learn``) can go on.
"""

from __future__ import annotations

from typing import Iterable


class Callback:
    """Override any of these; returning ``False`` (not ``None``) from an event stops the run."""

    def on_training_start(self, trainer) -> None:
        """Before the first step of this ``train()`` / ``learn()`` call."""

    def on_step(self, trainer) -> bool | None:
        """After every vector step of the envs (``trainer.step`` env steps so far) and its updates."""

    def on_episode_end(self, trainer, episode) -> bool | None:
        """A training episode ended (``episode.ret``, ``episode.length``, ``episode.success``)."""

    def on_eval(self, trainer, results: dict) -> bool | None:
        """An evaluation ran; ``results`` holds ``return_mean``, ``return_std``, ... and the task's metrics."""

    def on_checkpoint(self, trainer, path) -> bool | None:
        """A checkpoint was written to ``path``."""

    def on_training_end(self, trainer) -> None:
        """After the last step (also when a callback stopped the run), before the final evaluation."""


class StopTrainingOnRewardThreshold(Callback):
    """Stop once an evaluation's mean return (or another figure of it, ``metric``) reaches ``reward_threshold``."""

    def __init__(self, reward_threshold: float, metric: str = "return_mean"):
        self.reward_threshold, self.metric = float(reward_threshold), metric

    def on_eval(self, trainer, results: dict) -> bool:
        if self.metric not in results:
            from softac.config import ConfigError

            figures = ", ".join(k for k, v in results.items() if isinstance(v, float))
            raise ConfigError(f"StopTrainingOnRewardThreshold: the evaluation has no {self.metric!r}; valid: {figures}")
        if results[self.metric] < self.reward_threshold:
            return True
        print(f"stopping at step {trainer.step}: evaluation {self.metric} {results[self.metric]:.4g} reached "
              f"the threshold {self.reward_threshold:.4g}", flush=True)
        return False


class EveryNSteps(Callback):
    """Call ``fn(trainer)`` every ``n`` env steps (custom logging, schedules); its ``False`` stops the run."""

    def __init__(self, n: int, fn):
        if n < 1:
            raise ValueError(f"EveryNSteps: n must be >= 1, got {n}")
        self.n, self.fn, self._last = n, fn, None

    def on_step(self, trainer):
        due = trainer.step // self.n
        if self._last is None:
            self._last = due
        if due > self._last:
            self._last = due
            return self.fn(trainer)
        return None


class CallbackList(Callback):
    """Several callbacks as one: every event goes to each in order; any ``False`` stops the run."""

    def __init__(self, callbacks: Iterable[Callback] = ()):
        self.callbacks = list(callbacks)
        for cb in self.callbacks:
            if not isinstance(cb, Callback):
                raise TypeError(f"callbacks: {cb!r} is not a softac.callbacks.Callback")

    def _all(self, event: str, *args) -> bool:
        go_on = True
        for cb in self.callbacks:
            if getattr(cb, event)(*args) is False:
                go_on = False
        return go_on

    def on_training_start(self, trainer):
        self._all("on_training_start", trainer)

    def on_step(self, trainer):
        return self._all("on_step", trainer)

    def on_episode_end(self, trainer, episode):
        return self._all("on_episode_end", trainer, episode)

    def on_eval(self, trainer, results):
        return self._all("on_eval", trainer, results)

    def on_checkpoint(self, trainer, path):
        return self._all("on_checkpoint", trainer, path)

    def on_training_end(self, trainer):
        self._all("on_training_end", trainer)


def as_callback(callbacks) -> CallbackList:
    """A callback, a list of them, or None, as one :class:`CallbackList`."""
    if callbacks is None:
        return CallbackList()
    if isinstance(callbacks, Callback):
        return callbacks if isinstance(callbacks, CallbackList) else CallbackList([callbacks])
    return CallbackList(callbacks)
