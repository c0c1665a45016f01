"""torch.compile for the updates: when to compile, and a compiled step that falls back to eager.

The single-source steps (``softac.algos.sac_step``, ``td3_step``, ``ppo_step``) and the hand-written update kept
beside them (``softac.fast.sac``, TQC's) are pure functions of tensors that write their results in place.
Inductor turns the ~100-200 small ops around their matmuls into a few C++ kernels; the matmuls stay oneDNN's. A
failed compile fails before any tensor is written (``fullgraph``), so the eager function can take over the same call.
"""

from __future__ import annotations

import shutil
import time
import warnings

import torch

from softac.config import ConfigError

# Updates a run must make before ``algo.compile: auto`` compiles the update: compiling takes ~15 s here
# (~3 s from the on-disk cache) and saves ~1.5 ms per SAC update, so it pays back after ~10k updates.
# (PPO's minibatch step saves less per call and sets its own threshold: ``HandWritten.min_updates``.)
COMPILE_MIN_UPDATES = 10_000
# A compiled PPO minibatch step saves ~0.3 ms (of ~1 ms) here, so ``auto`` compiles runs of at least this many
# minibatch steps (~330k env steps with SB3's defaults), which pay back a ~15 s compile.
PPO_COMPILE_MIN_UPDATES = 50_000

# Inductor options tried in turn at the first compiled call: its C++ wrapper (~5 % faster than its Python
# one), then without it.
COMPILE_OPTIONS = ({"cpp_wrapper": True}, {})


def compiler_available() -> bool:
    """Whether Inductor can build CPU kernels here (it needs a C++ compiler)."""
    return any(shutil.which(c) for c in ("g++", "c++", "clang++"))


def should_compile(mode: str, total_updates: int | None, eligible: bool, min_updates: int = COMPILE_MIN_UPDATES) -> bool:
    """``algo.compile``'s rule: ``off`` never; ``auto`` when the run makes at least ``min_updates`` updates, which
    pay back the one-off compile; ``on`` always. Only ``eligible`` updates (the hand-written ones) compile; ``on``
    without a C++ compiler is a one-line error."""
    if not eligible or mode == "off" or (mode == "auto" and (total_updates or 0) < min_updates):
        return False
    if not compiler_available():
        if mode == "on":
            raise ConfigError("algo.compile=on needs a C++ compiler (g++ or clang on PATH) for torch.compile; "
                              "install one or set algo.compile=auto or off")
        return False
    return True


class CompiledStep:
    """A pure update function ``fn``, run eagerly until ``compile()``; then compiled at its first call, falling
    back to eager with a warning if that fails (``strict``: a one-line error instead). ``autograd``: ``fn`` takes
    its own gradients (``torch.autograd.grad``), which the compiled graph then holds too (Dynamo's
    ``trace_autograd_ops``: forward, backward and the optimiser step in one graph)."""

    def __init__(self, fn, name: str, autograd: bool = False):
        self.fn, self.name, self.step = fn, name, fn
        self._config = torch._dynamo.config.patch(trace_autograd_ops=True) if autograd else None
        self.compiled, self._strict, self._first = False, False, False
        self.compile_seconds: float | None = None

    def compile(self, strict: bool = False) -> None:
        self.compiled, self._strict, self._first = True, strict, True

    def __call__(self, *args):
        if self._first:
            return self._first_compiled_call(args)
        if self._config is not None and self.step is not self.fn:  # a compiled step (~10 us a call)
            with self._config:
                return self.step(*args)
        return self.step(*args)

    def _first_compiled_call(self, args):
        self._first, why = False, ""
        t = time.perf_counter()
        for options in COMPILE_OPTIONS:
            try:
                step = torch.compile(self.fn, fullgraph=True, dynamic=False, options=options)
                if self._config is not None:
                    with self._config:
                        out = step(*args)
                else:
                    out = step(*args)
            except Exception as e:  # noqa: BLE001 - any compiler failure: the eager step computes the same
                why = f"{type(e).__name__}: {str(e).strip().splitlines()[0] if str(e).strip() else ''}"[:200]
                continue
            self.step, self.compile_seconds = step, time.perf_counter() - t
            print(f"compiled the {self.name} in {self.compile_seconds:.1f} s", flush=True)
            return out
        if self._strict:
            raise ConfigError(f"algo.compile=on: torch.compile failed ({why}); set algo.compile=off")
        warnings.warn(f"torch.compile of the {self.name} failed ({why}); running it eagerly", stacklevel=3)
        self.compiled = False
        return self.step(*args)
