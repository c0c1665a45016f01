"""Refusing a policy whose weights or actions hold NaN or inf.

Its own module, below what refuses such a policy (loading it, evaluating it in a run, recording its video, its
reward terms), so that training, the videos and the policy loader need not import each other for it."""

from __future__ import annotations

import torch

from softac.store import CheckpointError


class NonFinitePolicy(CheckpointError):
    """A policy whose weights (or output) hold NaN or inf: whatever it did would be meaningless, so it is refused."""


def nonfinite_tensors(module: torch.nn.Module) -> list[str]:
    """The names of ``module``'s float parameters and buffers holding NaN or inf (one reduction each)."""
    named = (*module.named_parameters(), *module.named_buffers())
    return [name for name, t in named if t.is_floating_point() and not bool(torch.isfinite(t).all())]


def nonfinite_action(actor: torch.nn.Module, where: str) -> NonFinitePolicy:
    """The error for an action holding NaN or inf (a Gymnasium env steps on with it and returns NaN rewards),
    saying whether the actor's weights or its input caused it."""
    bad = nonfinite_tensors(actor)
    why = (f"its weights hold NaN or inf ({', '.join(bad[:3])})" if bad else
           "its weights are finite, so the observation holds NaN or inf or the network overflows on it")
    return NonFinitePolicy(f"{where}: the policy's action is NaN or inf: {why}")
