"""The Hardcore pilots side by side: eval return per env step and per CPU hour, from the logs in results/hardcore/.

    .venv/bin/python bench/hardcore_pilots.py                  # every pilot in results/hardcore/
    .venv/bin/python bench/hardcore_pilots.py --dir DIR        # another folder of NAME.eval.csv / NAME.cpu.csv

Each pilot NAME has ``NAME.eval.csv`` (its run's eval.csv: step, return_mean, success_rate, ...) and, where its CPU
time was sampled while it trained, ``NAME.cpu.csv`` (``unix time, run, CPU seconds, last logged step`` rows, one a
minute). A pilot's CPU seconds at an evaluation are read off the first sample at or after that step: the runs shared
2 cores with other work, so wall time says little about cost, while the process's CPU time (user + system) is what
the step cost it. CPU seconds restart at a resume; the samples are added up across restarts.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path


def cpu_at_steps(path: Path) -> list[tuple[int, float]]:
    """(step, cumulative CPU seconds) samples, a restart's counter added to the previous total."""
    rows = []
    with open(path) as f:
        for r in csv.reader(f):
            if len(r) >= 4 and r[2] and r[3]:
                rows.append((float(r[0]), float(r[2]), int(float(r[3]))))
    out, base, last = [], 0.0, 0.0
    for _, cpu, step in rows:
        if cpu < last:  # a new process: its counter restarted
            base += last
        last = cpu
        out.append((step, base + cpu))
    return out


def cpu_for(samples: list[tuple[int, float]], step: int) -> float | None:
    return next((c for s, c in samples if s >= step), None)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dir", type=Path, default=Path(__file__).resolve().parents[1] / "results" / "hardcore")
    args = p.parse_args(argv)
    evals = sorted(args.dir.glob("*.eval.csv"))
    if not evals:
        raise SystemExit(f"{args.dir}: no NAME.eval.csv here")
    print("| pilot | env step | eval return (20 unseen terrains) | success | CPU hours to here | return per CPU hour "
          "gained since the first eval |\n|---|---|---|---|---|---|")
    for path in evals:
        name = path.name[:-len(".eval.csv")]
        cpu_path = args.dir / f"{name}.cpu.csv"
        samples = cpu_at_steps(cpu_path) if cpu_path.exists() else []
        with open(path) as f:
            rows = list(csv.DictReader(f))
        first = None
        for r in rows:
            step, ret = int(float(r["step"])), float(r["return_mean"])
            cpu = cpu_for(samples, step)
            cpu_h = f"{cpu / 3600:.2f}" if cpu is not None else "?"
            gain = "—"
            if first is None:
                first = (ret, cpu)
            elif cpu is not None and first[1] is not None and cpu > first[1]:
                gain = f"{(ret - first[0]) / ((cpu - first[1]) / 3600):+.1f}"
            success = r.get("success_rate", "")
            success = f"{float(success):.0%}" if success not in ("", None) else "—"
            print(f"| {name} | {step:,} | {ret:.1f} | {success} | {cpu_h} | {gain} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
