"""The fast path: fused MLP kernels, and TQC's update with hand-written gradients (its default), eager or
compiled (SAC's other critics, TD3's and PPO's updates are only their single-source steps, ``softac.algos.sac_step``,
``td3_step`` and ``ppo_step``).
The learners (``softac.algos``) reach it only through this interface, and their readable autograd updates stay the
definition: tests pin every fast update to them (tests/test_fast_path.py, test_tqc.py, test_td3.py, test_ppo_step.py).

A learner asks three things:

- ``fused_dtype(cfg, device)``: the matmul dtype of its nets' fused MLP kernels (``FusedMLP``) for
  ``algo.precision``, ``auto`` resolved here for every learner (``resolve_precision``); None is the plain
  autograd modules, the reference;
- ``hand_written_update(learner)``: its update with hand-written gradients where its nets and optimizers fit one
  (``HandWritten.fits``), else None. The update is called as the learner's own would be, with the batch
  (``update(batch)``);
- ``compile_update(update, mode, total_updates)``: ``algo.compile``'s rule, and the compile itself.

Layout: ``mlp`` (the fused kernels, defined in ``softac.nets.fused`` since the nets run them), ``adam`` (Adam as
a kernel call or as tensor ops), ``compiled`` (torch.compile with an eager fallback), ``update`` (what a
hand-written update is), ``sac`` (TQC's hand-written update: a pure ``sac_step(spec, params...,
batch tensors)`` and the class that feeds it the learner's tensors).
"""

from __future__ import annotations

import torch

from softac.fast.compiled import COMPILE_MIN_UPDATES, PPO_COMPILE_MIN_UPDATES, compiler_available, should_compile
from softac.fast.mlp import FusedMLP, native_bf16
from softac.fast.update import HandWritten
from softac.learners import LEARNERS

# The matmul dtype of the fused MLP kernels for each resolved ``precision``; None is the plain autograd reference.
FUSED_DTYPE = {"bf16": torch.bfloat16, "fp32-fused": torch.float32, "fp32": None}

# Learners whose ``auto`` is fp32-fused wherever they run (PPO; why: its registry entry, softac.learners).
AUTO_FP32 = frozenset(name for name, e in LEARNERS.items() if e.auto_fp32)

# Learners or variants whose hand-written update runs instead of their single-source step (``softac.algos.sac_step``:
# autograd over ``softac.losses``): the registry entries' ``hand_written_variants`` (TQC's), a set that
# bench/speed.py --gate changes to measure one against the other.
HAND_WRITTEN: set[str] = {v for e in LEARNERS.values() for v in e.hand_written_variants}


def resolve_precision(learner: str, precision: str, device) -> str:
    """``algo.precision`` with ``auto`` resolved for ``learner`` on ``device``: bf16 where the device has native
    bfloat16 matmuls (emulated bf16 is slower than float32), else fp32-fused; fp32-fused always for
    ``AUTO_FP32`` (PPO). Any other value is itself."""
    if precision != "auto":
        return precision
    return "bf16" if learner not in AUTO_FP32 and native_bf16(device) else "fp32-fused"


def fused_dtype(cfg, device) -> torch.dtype | None:
    """The matmul dtype of learner config ``cfg``'s fused MLP kernels on ``device`` (None: no fused kernels)."""
    return FUSED_DTYPE[resolve_precision(cfg.name, cfg.precision, device)]


def hand_written_update(learner) -> HandWritten | None:
    """``learner``'s update with hand-written gradients (its ``cfg.name``'s), or None where its nets or optimizers
    are not ones that update computes (an image encoder, plain autograd modules, another optimizer)."""
    update = LEARNERS[learner.cfg.name].hand_written_class
    return update(learner) if update is not None and update.fits(learner) else None


def compile_update(update: HandWritten | None, mode: str, total_updates: int | None) -> bool:
    """A learner's ``compile_update``: compile its hand-written update as ``algo.compile`` says (``auto``: when the
    run makes at least the update's ``min_updates`` calls; see ``should_compile``); returns whether it is."""
    if update is None or not should_compile(mode, total_updates, True, update.min_updates):
        return False
    update.compile(strict=mode == "on")
    return True


__all__ = ["COMPILE_MIN_UPDATES", "PPO_COMPILE_MIN_UPDATES", "FUSED_DTYPE", "AUTO_FP32", "FusedMLP", "HandWritten",
           "compile_update", "compiler_available", "fused_dtype", "hand_written_update", "native_bf16",
           "resolve_precision"]
