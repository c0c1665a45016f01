"""Portable snapshots: a run's checkpoint without its replay, with the logs it has written, in one small file.

A 2M-step run whose machine is gone (a reclaimed spot instance, a laptop swapped, a disconnected notebook) goes on
anywhere from its snapshot: ``softac snapshot RUN --out FILE`` writes one, ``softac train --resume FILE --run-dir
NEW`` continues it in a new directory. It is not the uninterrupted run: the replay is not in the file (a Hardcore
replay is 0.2 GB), so the resumed run first refills ``learning_starts`` transitions with the current policy, as
``--resume`` of a run saved without its replay does, and its target networks restart as copies of the online
ones (left out of the file, a fifth of a TQC learner's state). The resumed run's ``config.yaml`` lists in
``run.resumed_from_snapshot`` the step of every such resumption, its ``train.csv`` rows carry the latest in the
``resumed_from_snapshot`` column, and ``softac plot`` marks it on the curves.

The file is a softac checkpoint (``softac eval FILE`` and ``softac export`` read it as one) with two more entries:
``snapshot`` (its format, the run and step it was taken from) and ``logs`` (train.csv, eval.csv and episodes.csv
up to the checkpoint's step, gzipped, and best.pt's policy).
"""

from __future__ import annotations

import csv
import gzip
import os
from datetime import datetime, timezone
from pathlib import Path

from softac.store import atomic_write
from softac.train.checkpoint import (BEST, CHECKPOINT, POLICY_KEYS, RESUME_KEYS, CheckpointError, load_checkpoint,
                                     save_checkpoint)

SNAPSHOT_FORMAT = 1
TARGET = "_target"  # a learner's target net is saved as "<net>_target" beside "<net>"
KIND = "softac-snapshot"
LOGS = ("train.csv", "eval.csv", "episodes.csv")


def rows_up_to(path: Path, step: int) -> str | None:
    """``path``'s CSV text cut to its header and the complete rows at or before ``step`` (a row a kill cut short, or
    one the run wrote after its checkpoint, is left out); None where there is no such file."""
    if not path.is_file():
        return None
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path} does not read ({e}); the snapshot needs the run's logs") from None
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]  # the last row was being appended when the file was read
    if not lines:
        return ""
    header = next(csv.reader([lines[0]]))
    kept = [lines[0]]
    for line in lines[1:]:
        row = next(csv.reader([line]), [])
        try:
            if len(row) == len(header) and float(row[header.index("step")]) <= step:
                kept.append(line)
        except ValueError:
            continue
    return "".join(kept)


def snapshot_state(run_dir: str | Path) -> dict:
    """The snapshot of ``run_dir`` at its last checkpoint, as a state dict."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError(f"softac snapshot takes a run directory, and {run_dir} is "
                              f"{'a file' if run_dir.exists() else 'not there'}")
    state = load_checkpoint(run_dir / CHECKPOINT, need=RESUME_KEYS)
    if "snapshot" in state:
        state.pop("snapshot")  # a run resumed from a snapshot: its own checkpoint is what this one is taken from
    step = state["step"]
    best = None
    if (run_dir / BEST).is_file():
        try:
            best = load_checkpoint(run_dir / BEST, need=POLICY_KEYS + ("eval",))
        except CheckpointError:
            best = None  # the resumed run writes a new one at its next evaluation that beats its best
    state.pop("format", None)
    state["buffer"] = None
    # Target networks are left out and restart as copies of their online nets: a fifth of a TQC learner's state,
    # for a Polyak average that follows them again within ~1/tau updates, in a run that refills its replay anyway.
    algo = state["algo"] = dict(state["algo"])
    targets = [k for k in algo if k.endswith(TARGET) and k[:-len(TARGET)] in algo]
    for k in targets:
        del algo[k]
    state["snapshot"] = {"format": SNAPSHOT_FORMAT, "kind": KIND, "run": run_dir.resolve().name, "step": step,
                         "written": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                         "targets_from_online": targets}
    # The logs gzipped: a 2M-step run's episodes.csv is ~1 MB of text.
    state["logs"] = {"csv": {name: gzip.compress(text.encode(), mtime=0) for name in LOGS
                             if (text := rows_up_to(run_dir / name, step)) is not None},
                     "best": best}
    return state


def write_snapshot(run_dir: str | Path, out: str | Path, force: bool = False) -> tuple[Path, dict]:
    """Write ``run_dir``'s snapshot to ``out`` (atomically; an existing file only with ``force``); returns the path
    and the snapshot's ``snapshot`` entry."""
    out = Path(out)
    _check_out(out)
    if out.exists() and not force:
        raise CheckpointError(f"{out} exists; pass --force to replace it, or give another --out")
    state = snapshot_state(run_dir)
    if out.exists() and out.resolve() in {(Path(run_dir) / n).resolve() for n in (CHECKPOINT, BEST)}:
        raise CheckpointError(f"--out {out} is the run's own {out.name}; write the snapshot elsewhere")
    save_checkpoint(state, out)
    return out, state["snapshot"]


def write_policy(run_dir: str | Path, out: str | Path, force: bool = False, best: bool = False) -> tuple[Path, dict]:
    """Write the run's final policy (``best``: best.pt's) alone to ``out``: the actor with its encoder, the config and
    env spec it is built from, no critic, optimiser or replay (hundreds of KB for an MLP). ``softac eval``,
    ``video`` and ``export`` read it as they read a run."""
    run_dir, out = Path(run_dir), Path(out)
    _check_out(out)
    if out.exists() and not force:
        raise CheckpointError(f"{out} exists; pass --force to replace it, or give another --out")
    if not run_dir.is_dir():
        raise CheckpointError(f"softac snapshot takes a run directory, and {run_dir} is "
                              f"{'a file' if run_dir.exists() else 'not there'}")
    state = load_checkpoint(run_dir / (BEST if best else CHECKPOINT), need=POLICY_KEYS)
    policy = {"config": state["config"], "env_spec": state.get("env_spec"), "step": state["step"],
              "algo": {"actor": state["algo"]["actor"]}, "policy_only": True,
              "source": {"run": run_dir.resolve().name, "which": "best" if best else "final"}}
    if "eval" in state:
        policy["eval"] = state["eval"]
    save_checkpoint(policy, out)
    return out, {"run": run_dir.resolve().name, "step": state["step"]}


def _check_out(out: Path) -> None:
    if out.is_dir():
        raise CheckpointError(f"--out {out} is a directory; give the file's name (e.g. {out}/run.pt)")
    if not out.parent.is_dir():
        raise CheckpointError(f"--out {out}: its folder {out.parent} does not exist")


def load_snapshot(path: str | Path, device: str = "cpu") -> dict:
    """A snapshot written by :func:`write_snapshot`; a damaged file, a plain checkpoint or another program's file
    is refused in one line."""
    path = Path(path)
    state = load_checkpoint(path, device, need=RESUME_KEYS)  # truncated, not a softac file: one line already
    meta = state.get("snapshot")
    if not isinstance(meta, dict) or meta.get("kind") != KIND:
        raise CheckpointError(f"{path} is a softac checkpoint, not a portable snapshot: resume its run directory "
                              f"with `softac train --resume RUN_DIR`, or write a snapshot with `softac snapshot "
                              f"RUN_DIR --out FILE`")
    if meta.get("format") != SNAPSHOT_FORMAT:
        raise CheckpointError(f"{path} is a snapshot of format {meta.get('format')!r}; this softac reads format "
                              f"{SNAPSHOT_FORMAT}")
    logs = state.get("logs")
    try:
        logs["csv"] = {name: gzip.decompress(data).decode() for name, data in logs["csv"].items()}
    except (TypeError, KeyError, AttributeError, OSError, EOFError, UnicodeDecodeError, gzip.BadGzipFile):
        raise CheckpointError(f"{path} is a damaged snapshot (its logs are missing or do not read)") from None
    algo = state["algo"]
    for k in meta.get("targets_from_online", []):
        if not isinstance(algo, dict) or k[:-len(TARGET)] not in algo:
            raise CheckpointError(f"{path} is a damaged snapshot (it has no {k[:-len(TARGET)]} for {k})")
        algo[k] = {name: t.clone() for name, t in algo[k[:-len(TARGET)]].items()}
    if meta.get("step") != state["step"]:
        raise CheckpointError(f"{path} is a damaged snapshot (taken at step {meta.get('step')!r}, holding step "
                              f"{state['step']})")
    return state


def restore_logs(state: dict, run_dir: Path) -> None:
    """Write a snapshot's logs and best policy into the new run directory ``run_dir``."""
    from softac.train.loop import write_best_eval

    logs = state["logs"]
    for name, text in logs["csv"].items():
        atomic_write(run_dir / name, text)
    best = logs.get("best")
    if best is not None:
        save_checkpoint({k: v for k, v in best.items() if k != "format"}, run_dir / BEST)
        write_best_eval(dict(best["eval"]), run_dir)


def describe(meta: dict, out: Path) -> str:
    size = os.path.getsize(out)
    return (f"snapshot of {meta['run']} at step {meta['step']:,} written to {out} ({size / 2**20:.1f} MB, no replay); "
            f"`softac train --resume {out} --run-dir NEW` goes on from it on any machine")

