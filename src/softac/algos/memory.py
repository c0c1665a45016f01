"""The memory check a learner's networks get before they are built, as the replay's (``buffers.replay.check_fits``):
widths, critics or batches too large for the machine are one line, not an allocator traceback or a machine that
swaps for an hour."""

from __future__ import annotations

import math

import numpy as np

from softac.buffers.replay import memory_bytes
from softac.config import ConfigError

FLOAT = 4  # bytes of a float32


def learner_bytes(cfg, obs_space, action_dim: int) -> int:
    """A lower bound on the bytes a learner of ``cfg`` (an algo section with ``hidden_sizes``) holds: the MLP
    weights of its actor and of its critics and their targets, with Adam's two moments of each, and one batch's
    activations through the actor and every critic. Image leaves (read through a CNN or a ViT) count for no
    input width, so the bound never refuses what fits."""
    hidden = [int(h) for h in getattr(cfg, "hidden_sizes", ())]
    vector = sum(math.prod(s.shape) for s in obs_space.spaces.values() if np.dtype(s.dtype) != np.uint8)

    def mlp(inputs: int, outputs: int) -> int:
        dims = [inputs, *hidden, outputs]
        return sum(a * b + b for a, b in zip(dims, dims[1:]))

    n_critics = int(getattr(cfg, "n_critics", 1))
    actor = mlp(vector, 2 * action_dim)
    critics = n_critics * mlp(vector + action_dim, 1)
    weights = (actor + critics) * 3 + critics  # weights and two Adam moments; the critics' targets
    activations = int(getattr(cfg, "batch_size", 1)) * sum(hidden) * (1 + n_critics)
    return (weights + activations) * FLOAT


def check_learner_fits(cfg, obs_space, action_dim: int, device) -> None:
    """Refuse, before any network is allocated, a learner larger than the memory it would live in."""
    if not hasattr(cfg, "hidden_sizes"):
        return  # a learner without networks (SARSA's table states its own size)
    total = memory_bytes(device)
    need = learner_bytes(cfg, obs_space, action_dim)
    if total is None or need <= total:
        return
    gib = lambda n: f"{n / 2**30:,.1f} GiB"
    where = "this machine" if device.type == "cpu" else str(device)
    raise ConfigError(f"algo: networks of hidden_sizes {list(cfg.hidden_sizes)} with {getattr(cfg, 'n_critics', 1)} "
                      f"critic(s), trained on batches of {cfg.batch_size:,}, need at least {gib(need)} of memory "
                      f"(weights, Adam's moments, one batch's activations), and {where} has {gib(total)}; give "
                      f"smaller algo.hidden_sizes, algo.n_critics or algo.batch_size")
