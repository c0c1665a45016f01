"""What the training loop, checkpoints, evaluation and export call on a learner, stated once.

``Learner`` is the contract (a Protocol); ``LearnerBase`` gives the optional hooks their defaults, so a learner
subclasses it and defines only what it does. Callers read these members and nothing else of a learner: no
``getattr(learner, name, default)`` probing.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch


@runtime_checkable
class Learner(Protocol):
    cfg: Any
    """Its ``algo`` section (the schema of its registry entry, softac.learners)."""
    device: torch.device
    actor: torch.nn.Module
    """The deployable policy, ``actor.act(obs, deterministic)``: what evaluation, videos, export and ``best.pt``
    read. It needs no critic and no privileged leaf."""
    off_policy: bool
    """True: the loop keeps a replay and calls ``update(batch)``. False: the learner keeps its own memory and
    learns in ``observe`` (PPO's rollouts, SARSA's one step)."""
    schedules: Any
    """What moves over the run (``softac.schedules.LearnerSchedules``: learning rates, exploration), set by the
    loop from the step alone; None where nothing does."""
    replay_sequences: Any
    """``softac.buffers.sequence.SequenceSettings`` where the replay samples windows of steps (recurrent SAC),
    else None."""
    reset_every: int
    """``algo.reset_every``: the loop calls ``reset_networks`` every this many env steps; 0 never."""

    def act(self, obs: dict[str, torch.Tensor], deterministic: bool = False) -> torch.Tensor:
        """Training actions ``[B, A]`` in [-1, 1] for a batch of observations (``deterministic``: the mean)."""

    def update(self, batch) -> dict[str, torch.Tensor]:
        """An off-policy learner's gradient step on a replay batch -> its metrics (tensors, no host sync)."""

    def observe(self, transition) -> dict | None:
        """Each vector env step (``softac.train.collector.Transition``), after it is taken: an on-policy learner's
        update, which returns its metrics (with ``updates``, the gradient steps it took) when it made one."""

    @staticmethod
    def planned_updates(cfg) -> int:
        """The gradient steps a run of ``cfg`` (the whole config: ``run.total_steps``, ``env.n_envs``) makes."""

    def compile_update(self, total_updates: int | None = None) -> bool:
        """Compile the update as ``algo.compile`` says (``auto``: when ``total_updates`` pay the compile back);
        returns whether it is compiled."""

    def reset_networks(self) -> None:
        """``algo.reset_every``'s reset of the nets of ``algo.reset`` to their initial weights."""

    def summary(self) -> str | None:
        """A line the run prints before it starts (SARSA: the size of its table), or None."""

    def read_keys(self) -> tuple[str, ...] | None:
        """The observation leaves its nets read, which are all the replay stores; None: every leaf."""

    def state_dict(self) -> dict:
        """Tensors and plain data only: checkpoints are loaded with ``weights_only=True``."""

    def load_state_dict(self, state: dict) -> None: ...


def encoder_keys(*nets) -> tuple[str, ...] | None:
    """The leaves that ``nets``' encoders read together (sorted), or None where one of them does not say which
    (a recurrent or an image encoder that reads every leaf)."""
    keys: set = set()
    for net in nets:
        read = getattr(net.encoder, "keys", None)
        if read is None:
            return None
        keys |= set(read)
    return tuple(sorted(keys))


class LearnerBase:
    """The defaults of ``Learner``'s optional members: off-policy, nothing scheduled, a replay of single steps, no
    resets, nothing to observe, compile or summarise, every leaf stored; ``update`` only where a learner takes
    batches."""

    off_policy = True
    schedules = None
    replay_sequences = None
    reset_every = 0

    def update(self, batch) -> dict:
        raise NotImplementedError(f"{type(self).__name__} learns from its own steps, in observe; it takes no batch")

    def observe(self, transition) -> dict | None:
        return None

    @staticmethod
    def planned_updates(cfg) -> int:
        # Every update_every vector steps the loop runs update_every * gradient_steps * n_envs updates:
        # gradient_steps per env step, whatever update_every and n_envs are.
        return max(0, cfg.run.total_steps - cfg.algo.learning_starts) * cfg.algo.gradient_steps

    def compile_update(self, total_updates: int | None = None) -> bool:
        return False

    def reset_networks(self) -> None:
        raise NotImplementedError(f"{type(self).__name__} has no periodic resets (algo.reset_every)")

    def summary(self) -> str | None:
        return None

    def read_keys(self) -> tuple[str, ...] | None:
        return None


__all__ = ["Learner", "LearnerBase", "encoder_keys"]
