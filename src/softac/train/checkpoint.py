"""Checkpoints: state dicts of tensors and plain data, written atomically, loaded with weights_only=True."""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import torch

CHECKPOINT = "checkpoint.pt"
FORMAT = 1


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used, worded as one line."""


def save_checkpoint(state: dict, path: Path) -> None:
    """Write, fsync, rename: a run killed at any moment leaves the previous checkpoint intact."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save({"format": FORMAT, **state}, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def find_checkpoint(run_or_file: str | Path) -> Path:
    p = Path(run_or_file)
    if p.is_dir():
        p = p / CHECKPOINT
    if not p.exists():
        raise CheckpointError(f"no checkpoint at {p}: give a run directory holding {CHECKPOINT}, or the file itself")
    return p


def load_checkpoint(run_or_file: str | Path, device="cpu") -> dict:
    p = find_checkpoint(run_or_file)
    try:
        state = torch.load(p, map_location=device, weights_only=True)
    except (RuntimeError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError, ValueError, OSError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{p} is truncated or not a softac checkpoint ({first[:120]})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT or "config" not in state:
        raise CheckpointError(f"{p} is not a softac checkpoint (format {FORMAT})")
    return state
