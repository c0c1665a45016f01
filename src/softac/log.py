"""Run logging: CSV files (train.csv, eval.csv), TensorBoard, and the progress bar."""

from __future__ import annotations

import bisect
import contextlib
import csv
import io
import time
from pathlib import Path

from softac.store import append, atomic_write, fsync_file, os_error, write_failure


class CSVLog:
    """Append-only CSV whose columns are fixed by the first row written.

    A row is appended whole or not at all; the file is rewritten (a column added, rows dropped on resume) only
    through a temporary file and a rename, so a kill or a full disk never leaves a half-written log."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.fields: list[str] | None = None
        if self.path.exists() and self.path.stat().st_size:
            with open(self.path, newline="") as f:
                self.fields = next(csv.reader(f), None)

    def write(self, row: dict) -> None:
        new = self.fields is None
        if not new and any(k not in self.fields for k in row):
            # A column that appears later (losses once updates start) widens the file instead of being dropped.
            fields = self.fields + [k for k in row if k not in self.fields]
            self._rewrite(fields, self._rows())
            self.fields = fields
        if new:
            self._rewrite(list(row), [])
            self.fields = list(row)
        append(self.path, _csv_text(self.fields, [row]).encode())

    def _rows(self) -> list[dict]:
        with open(self.path, newline="") as f:
            return list(csv.DictReader(f))

    def _rewrite(self, fields: list[str], rows: list[dict]) -> None:
        atomic_write(self.path, _csv_text(fields, rows, header=True))

    def truncate_after(self, step: int) -> None:
        """Drop rows past ``step`` (a resumed run rewrites them)."""
        if not self.path.exists() or self.fields is None:
            return
        rows = self._rows()
        kept = [r for r in rows if _step(r) <= step]
        if len(kept) < len(rows):
            self._rewrite(self.fields, kept)

    def sync(self) -> None:
        fsync_file(self.path)

    def count(self) -> int:
        """The rows the file holds."""
        return len(self._rows()) if self.fields is not None else 0


class DamagedLog(ValueError):
    """A run's CSV log that a resume can neither trust nor repair (it disagrees with the checkpoint), in one line."""


def repaired_log(path: Path, step: int, rows: int | None = None, steps: list | None = None,
                 unique: bool = True) -> tuple[str | None, str | None]:
    """What a resume from the checkpoint of ``step`` keeps of the CSV log at ``path``: ``(text, note)``, where
    ``text`` is the log cut back to its last complete row at or before ``step`` (None: keep the file as it is;
    ``""``: remove it, it held no row) and ``note`` says what was repaired besides rows past ``step``.

    Repaired: a row cut short (a kill mid-append: no newline at its end), a header cut short with no row after it,
    a row written twice in a row (``unique``: a step a log holds once). Refused as :class:`DamagedLog`, naming the
    file and line: text that is not UTF-8, a row whose fields or step do not read, steps out of order, and a log
    that does not hold the ``rows`` rows (up to ``step``; with ``steps``, at exactly those steps) that the run had
    written when its checkpoint was taken."""
    if not path.is_file() or not path.stat().st_size:
        return None, None
    raw = path.read_bytes()
    aside = f"nothing was changed: restore it, or move it aside to resume with a new {path.name}"
    try:
        text = raw.decode()
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise DamagedLog(f"{path}, line {line}: not UTF-8 text (byte {e.start}); {aside}") from None
    complete, _, partial = text.rpartition("\n")
    lines = complete.split("\n") if complete or text.endswith("\n") else []
    notes = []
    if partial:
        notes.append(f"dropped a row cut short at line {len(lines) + 1}")
    header = next(csv.reader(lines[:1]), [])
    if not header or header[0] != "step":
        if len(lines) <= 1 and not rows:  # a header alone (or less), cut short: the log held nothing yet
            return "", f"{path}: held only a header cut short; it starts again"
        if len(lines) <= 1:
            raise DamagedLog(f"{path} disagrees with the checkpoint of step {step}: it holds 0 rows (a header cut "
                             f"short) where the run had written {rows}; {aside}")
        raise DamagedLog(f"{path}, line 1: the header {','.join(header)[:80]!r} does not begin with the step "
                         f"column; {aside}")
    kept, last, twice = [lines[0]], None, 0
    for i, line in enumerate(lines[1:], start=2):
        fields = next(csv.reader([line]), [])
        try:
            at = float(fields[0]) if fields else float("nan")
        except ValueError:
            at = float("nan")
        if at > step:
            break  # the rows of steps after the checkpoint, which the resumed run writes again
        if at != at:
            raise DamagedLog(f"{path}, line {i}: the step {(fields or [''])[0][:40]!r} is not a number; {aside}")
        if len(fields) != len(header):
            raise DamagedLog(f"{path}, line {i}: {len(fields)} fields where the header names {len(header)}; "
                             f"{aside}")
        if last is not None and (at < last or (unique and at == last)):
            if at == last and line == kept[-1]:
                twice += 1
                continue
            raise DamagedLog(f"{path}, line {i}: step {at:g} comes after step {last:g}; {aside}")
        kept.append(line)
        last = at
    if twice:
        notes.append(f"dropped {twice} row{'s' * (twice > 1)} written twice")
    held = len(kept) - 1
    if rows is not None and held != rows:
        raise DamagedLog(f"{path} disagrees with the checkpoint of step {step}: it holds {held} rows up to that step "
                         f"where the run had written {rows} ({'missing' if held < rows else 'extra'} rows); {aside}")
    if steps is not None and [float(next(csv.reader([r]))[0]) for r in kept[1:]] != [float(x) for x in steps]:
        raise DamagedLog(f"{path} disagrees with the checkpoint of step {step}: its rows are not at the steps of the "
                         f"run's evaluations; {aside}")
    out = "\n".join(kept) + "\n"
    note = f"{path}: {' and '.join(notes)} (the log goes on from step {last:g})" if notes else None
    return (None if out == text else out), note


def _step(row: dict) -> float:
    """A row's step; a row cut short by a crash (no step) counts as past any checkpoint, so it is dropped."""
    try:
        return float(row["step"])
    except (TypeError, ValueError, KeyError):
        return float("inf")


def _csv_text(fields: list[str], rows: list[dict], header: bool = False) -> str:
    out = io.StringIO()
    w = csv.DictWriter(out, fields, extrasaction="ignore")
    if header:
        w.writeheader()
    w.writerows(rows)
    return out.getvalue()


def read_csv(path: Path) -> list[dict]:
    """A run's CSV log as rows of floats (an empty cell: NaN). Text that is not UTF-8 or a cell that is not a number
    is a one-line :class:`DamagedLog` naming the file and line."""
    raw = Path(path).read_bytes()
    try:
        text = raw.decode()
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise DamagedLog(f"{path}, line {line}: not UTF-8 text (byte {e.start}); a softac log is numbers") from None
    reader = csv.DictReader(io.StringIO(text))
    rows = []
    for r in reader:
        try:
            rows.append({k: float(v) if v not in ("", None) else float("nan") for k, v in r.items()})
        except (TypeError, ValueError):
            bad = next((f"{k}={v!r}" for k, v in r.items() if not _is_number(v)), "a cell")
            raise DamagedLog(f"{path}, line {reader.line_num}: {bad[:60]} is not a number; a softac log holds "
                             f"numbers (was the file edited or cut?)") from None
    return rows


def _is_number(v) -> bool:
    if v in ("", None):
        return True
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return True


def term_columns(episodes, prefix: str = "") -> dict[str, float]:
    """``{prefix}term_<name>``: the mean over ``episodes`` of each reward term's sum over an episode
    (``Episode.reward_terms``, for a task whose reward is a sum of named terms); no columns for other tasks."""
    names = dict.fromkeys(k for e in episodes for k in e.reward_terms)
    return {f"{prefix}term_{k}": sum(v) / len(v)
            for k in names for v in [[e.reward_terms[k] for e in episodes if k in e.reward_terms]]}


LOGS = ("train", "eval", "episodes")


class RunLogger:
    """Writes scalars to ``train.csv`` / ``eval.csv`` and TensorBoard in the run directory."""

    def __init__(self, run_dir: Path, tensorboard: bool = True):
        self.train = CSVLog(run_dir / "train.csv")
        self.eval = CSVLog(run_dir / "eval.csv")
        self.episodes = CSVLog(run_dir / "episodes.csv")
        self._rows = {kind: getattr(self, kind).count() for kind in LOGS}
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(run_dir / "tb"))
            except ImportError:
                self.tb = None

    def truncate_after(self, step: int) -> None:
        for f in (self.train, self.eval, self.episodes):
            f.truncate_after(step)

    @staticmethod
    def repair(run_dir: Path, step: int, written: dict | None = None, eval_steps: list | None = None) -> list[str]:
        """Cut each log of ``run_dir`` back to its last complete row at or before ``step`` (a resume's), repairing
        what a kill leaves; ``written``: the rows each log held when the checkpoint was taken (``rows``), checked
        against the file. All three are checked before any is rewritten; returns the notes of what was repaired.
        Raises :class:`DamagedLog`."""
        written = written or {}
        plans = [(run_dir / f"{kind}.csv", *repaired_log(run_dir / f"{kind}.csv", step, written.get(kind),
                                                         eval_steps if kind == "eval" and written else None,
                                                         unique=kind != "episodes"))
                 for kind in LOGS]
        for path, text, _ in plans:
            if text == "":
                path.unlink()
            elif text is not None:
                atomic_write(path, text)
        return [note for _, _, note in plans if note]

    def rows(self) -> dict:
        """The rows each log holds (counted at open, then as written), as a checkpoint keeps them."""
        return dict(self._rows)

    def sync(self) -> None:
        """fsync the CSVs: a checkpoint written after this finds every row up to its step on disk."""
        for f in (self.train, self.eval, self.episodes):
            f.sync()

    def log(self, kind: str, step: int, values: dict) -> None:
        getattr(self, kind).write({"step": step, **values})
        self._rows[kind] += 1
        if self.tb is not None:
            try:
                for k, v in values.items():
                    self.tb.add_scalar(f"{kind}/{k}", v, step)
            except Exception as e:  # TensorBoard's writer thread hands on the error of a write that failed
                cause = os_error(e)
                if cause is None:
                    raise
                raise write_failure(self.tb.log_dir, cause) from None

    def close(self) -> None:
        if self.tb is not None:
            tb, self.tb = self.tb, None
            # TensorBoard's files are a view of the CSVs: a failure to finish them (a full disk) must not hide the
            # error that stopped the run, which has been raised already.
            with contextlib.suppress(Exception):
                tb.close()


class Progress:
    """A progress bar with steps, steps/s, the last eval return and the ETA (rich).

    The first ``warmup`` steps (an off-policy learner's uniform random actions before its first update) run many
    times faster than the steps that update, so the rate and the ETA count only the steps after the warm-up: a
    rate taken over the warm-up would promise seconds where minutes are left. During the warm-up the ETA reads
    ``-:--:-- (warm-up)``; after it, ``-:--:--`` for ``ETA_AFTER`` seconds, then the steps left at the rate of the
    latter half of the time since the warm-up ended. That half forgets the first updates' one-off cost (a
    ~15 s torch.compile) as the run goes on, and on a long run spans many evaluations, which recur."""

    ETA_AFTER = 1.0  # seconds of updating steps before their rate is trusted
    SAMPLES = 512  # (time, step) points kept to find the half-way one, evenly thinned

    def __init__(self, total: int, start: int = 0, enabled: bool = True, label: str = "train", warmup: int = 0):
        self.total, self.enabled, self.warmup = total, enabled, warmup
        self.t0, self.s0 = time.perf_counter(), start
        # (time, step) since the updating steps began, oldest first; a run resumed past its warm-up begins there.
        self._samples: list[tuple[float, int]] = [(self.t0, start)] if start >= warmup else []
        self._spacing = 0.1
        self.bar, self._last = None, 0.0
        if enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress as RichProgress, TextColumn

            self.bar = RichProgress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                    TextColumn("{task.fields[rate]:>6.0f} steps/s"), TextColumn("eval {task.fields[eval]}"),
                                    TextColumn("ETA {task.fields[eta]}"), transient=False)
            self.bar.start()
            self.task = self.bar.add_task(label, total=total, completed=start, eval="-",
                                          **self._figures(start, self.t0))

    def _record(self, now: float, step: int) -> None:
        if self._samples and now - self._samples[-1][0] < self._spacing:
            return
        self._samples.append((now, step))
        if len(self._samples) > self.SAMPLES:
            del self._samples[1::2]  # keeps the first, where the warm-up ended
            self._spacing *= 2

    def _figures(self, step: int, now: float) -> dict:
        """The steps/s and ETA fields at ``step`` and time ``now``: the warm-up's rate during it, else the rate
        since the updating steps' half-way point in time."""
        if not self._samples:
            return {"rate": (step - self.s0) / max(now - self.t0, 1e-9), "eta": "-:--:-- (warm-up)"}
        began = self._samples[0][0]
        i = bisect.bisect_right(self._samples, (began + now) / 2, key=lambda sample: sample[0]) - 1
        t, s = self._samples[max(i, 0)]
        rate = (step - s) / max(now - t, 1e-9)
        if step >= self.total:
            return {"rate": rate, "eta": "0:00:00"}
        if now - began < self.ETA_AFTER or step == s:
            return {"rate": rate, "eta": "-:--:--"}
        minutes, seconds = divmod(round((self.total - step) / rate), 60)
        return {"rate": rate, "eta": f"{minutes // 60}:{minutes % 60:02d}:{seconds:02d}"}

    def update(self, step: int, last_eval: float | None = None) -> None:
        # Called every env step: redraw at most 10 times a second, not on the training loop's hot path.
        if self.bar is None:
            return
        now = time.perf_counter()
        if step >= self.warmup:
            self._record(now, step)
        if now - self._last < 0.1 and step < self.total:
            return
        self._last = now
        fields = self._figures(step, now)
        if last_eval is not None:
            fields["eval"] = f"{last_eval:.1f}"
        self.bar.update(self.task, completed=step, **fields)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
