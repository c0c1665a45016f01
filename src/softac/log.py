"""Run logging: CSV files (train.csv, eval.csv), TensorBoard, and the progress bar."""

from __future__ import annotations

import csv
import time
from pathlib import Path


class CSVLog:
    """Append-only CSV whose columns are fixed by the first row written."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.fields: list[str] | None = None
        if self.path.exists() and self.path.stat().st_size:
            with open(self.path) as f:
                self.fields = next(csv.reader(f), None)

    def write(self, row: dict) -> None:
        new = self.fields is None
        if not new and any(k not in self.fields for k in row):
            # A column that appears later (losses once updates start) widens the file instead of being dropped.
            with open(self.path) as f:
                rows = list(csv.DictReader(f))
            self.fields += [k for k in row if k not in self.fields]
            with open(self.path, "w", newline="") as f:
                w = csv.DictWriter(f, self.fields)
                w.writeheader()
                w.writerows(rows)
        if new:
            self.fields = list(row)
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, self.fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)

    def truncate_after(self, step: int) -> None:
        """Drop rows past ``step`` (a resumed run rewrites them)."""
        if not self.path.exists() or self.fields is None:
            return
        with open(self.path) as f:
            rows = [r for r in csv.DictReader(f) if float(r["step"]) <= step]
        with open(self.path, "w", newline="") as f:
            w = csv.DictWriter(f, self.fields)
            w.writeheader()
            w.writerows(rows)


def read_csv(path: Path) -> list[dict]:
    with open(path) as f:
        return [{k: float(v) if v not in ("", None) else float("nan") for k, v in r.items()} for r in csv.DictReader(f)]


class RunLogger:
    """Writes scalars to ``train.csv`` / ``eval.csv`` and TensorBoard in the run directory."""

    def __init__(self, run_dir: Path, tensorboard: bool = True):
        self.train = CSVLog(run_dir / "train.csv")
        self.eval = CSVLog(run_dir / "eval.csv")
        self.episodes = CSVLog(run_dir / "episodes.csv")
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

    def log(self, kind: str, step: int, values: dict) -> None:
        getattr(self, kind).write({"step": step, **values})
        if self.tb is not None:
            for k, v in values.items():
                self.tb.add_scalar(f"{kind}/{k}", v, step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


class Progress:
    """A progress bar with steps, steps/s, the last eval return and the ETA (rich)."""

    def __init__(self, total: int, start: int = 0, enabled: bool = True, label: str = "train"):
        self.total, self.enabled = total, enabled
        self.t0, self.s0 = time.perf_counter(), start
        self.bar, self._last = None, 0.0
        if enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress as RichProgress, TextColumn, TimeRemainingColumn

            self.bar = RichProgress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                    TextColumn("{task.fields[rate]:>6.0f} steps/s"), TextColumn("eval {task.fields[eval]}"),
                                    TextColumn("ETA"), TimeRemainingColumn(), transient=False)
            self.bar.start()
            self.task = self.bar.add_task(label, total=total, completed=start, rate=0.0, eval="-")

    def update(self, step: int, last_eval: float | None = None) -> None:
        # Called every env step: redraw at most 10 times a second, not on the training loop's hot path.
        now = time.perf_counter()
        if self.bar is None or (now - self._last < 0.1 and step < self.total):
            return
        self._last = now
        rate = (step - self.s0) / max(time.perf_counter() - self.t0, 1e-9)
        fields = {"rate": rate}
        if last_eval is not None:
            fields["eval"] = f"{last_eval:.1f}"
        self.bar.update(self.task, completed=step, **fields)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
