"""Checkpoints: state dicts of tensors and plain data, written atomically, loaded with weights_only=True."""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

import torch

from softac.store import CheckpointError, atomic_write  # noqa: F401 (CheckpointError re-exported: its home was here)

CHECKPOINT = "checkpoint.pt"
# The best policy a run passed through (SB3's EvalCallback ``best_model``): the policy alone, with the step and the
# figures of the evaluation that picked it; BEST_EVAL has those figures as YAML for tables that read runs without torch.
BEST = "best.pt"
BEST_EVAL = "best_eval.yaml"
FORMAT = 1
# What every reader of a checkpoint needs (eval, export, video: the config, the learner and its step), and what
# a resumed run needs besides; a file without them is refused in one line naming what is missing.
POLICY_KEYS = ("config", "algo", "step")
RESUME_KEYS = POLICY_KEYS + ("updates", "elapsed", "evals", "collector", "rng", "buffer")


def save_checkpoint(state: dict, path: Path) -> None:
    """Write, fsync, rename (:func:`softac.store.atomic_write`): a run killed at any moment leaves the previous
    checkpoint intact, and a failed write (disk full) removes its partial file and raises ``WriteError``."""
    atomic_write(path, lambda f: torch.save({"format": FORMAT, **state}, f))


def find_checkpoint(run_or_file: str | Path) -> Path:
    p = Path(run_or_file)
    if p.is_dir():
        p = p / CHECKPOINT
    if not p.exists():
        raise CheckpointError(f"no checkpoint at {p}: give a run directory holding {CHECKPOINT}, or the file itself")
    return p


def find_best(run_dir: str | Path) -> Path:
    """``RUN/best.pt``; one line saying what the run holds instead where it has none."""
    p = Path(run_dir)
    if not p.is_dir():
        what = "a file" if p.exists() else "not there"
        raise CheckpointError(f"--best takes a run directory, and {p} is {what}; give the run directory holding {BEST}")
    best = p / BEST
    if not best.is_file():
        held = [name for name in (CHECKPOINT,) if (p / name).is_file()]
        raise CheckpointError(f"{p} holds no {BEST} (a run writes it at each evaluation that beats its best so far); "
                              f"it holds {', '.join(held) or 'no checkpoint either'}"
                              f"{': drop --best to use its final policy' if held else ''}")
    return best


def load_checkpoint(run_or_file: str | Path, device="cpu", need: tuple[str, ...] = POLICY_KEYS) -> dict:
    """The checkpoint's state, read with ``weights_only=True``; it must hold the keys in ``need``."""
    p = find_checkpoint(run_or_file)
    try:
        state = torch.load(p, map_location=device, weights_only=True)
    # (KeyError, IndexError: a file that is not a zip, read as a legacy pickle, refers to memo entries it lacks)
    except (RuntimeError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError, ValueError, OSError, KeyError,
            IndexError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{p} is truncated or not a softac checkpoint ({first[:120]})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT or "config" not in state:
        raise CheckpointError(f"{p} is not a softac checkpoint (format {FORMAT})")
    missing = [k for k in need if k not in state]
    if missing:
        raise CheckpointError(f"{p} lacks {', '.join(map(repr, missing))}: a softac checkpoint holds "
                              f"{', '.join(need)}")
    if "step" in need and (isinstance(state["step"], bool) or not isinstance(state["step"], int)
                           or state["step"] < 0):
        raise CheckpointError(f"{p} has step {state['step']!r}; a softac checkpoint's step is a whole number >= 0")
    return state
