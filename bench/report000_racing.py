"""Report 000's experiment: ``softac compare`` over its agents x seeds, plus the CarRacing-v3 score of each run.

    .venv/bin/python bench/report000_racing.py experiments/report000-racing.yaml [key=value ...]
        [--seeds 0 1 2] [--jobs 2] [--out DIR] [--score-only] [--score-episodes 5]

The runs, ``comparison.md`` and ``comparison.png`` (eval return against env steps and against
training wall time, mean ± std over seeds: report 000's figure 10) are ``softac compare``'s. Then
every run with a checkpoint (finished or not: a partial run is scored where it stands) has its
deterministic policy scored (and the score kept in the run's ``carracing_score.json``, which stands in for a
run kept without its checkpoint, finished or stopped) with CarRacing-v3's own rules (``env.racing.rules=carracing``: its
reward and its endings) on tracks no run trained or evaluated on, so results compare with
published CarRacing-v3 scores; ``carracing.md`` is that table, followed by the issues' learning goals as
the runs stand: each asymmetric agent's return within 10 % of the symmetric one's at equal steps on every seed
(the mean of each seed's last 5 evaluations up to the last step both reached), >= 800 CarRacing-v3 score by 500k
env frames (agent steps x action repeat), and >= 700 at 300k for the agent on the DINO-pretrained ViT.
"""

from __future__ import annotations

import argparse
import json
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from softac.compare import compare, last_step, load_experiment, write_report
from softac.config import ConfigError, replace
from softac.log import read_csv
from softac.policy import load_learner
from softac.train.evaluate import evaluate

SCORE_SEED = 20_000_000  # CarRacing-v3 scoring tracks never overlap training or evaluation seeds
SCORE_FILE = "carracing_score.json"
RECENT = 5  # evaluations averaged for the equal-steps comparison: one evaluation of 3 episodes swings a lot


def carracing_score(run_dir: Path, episodes: int) -> dict:
    """The run's deterministic policy under CarRacing-v3's rules; also the env steps it had trained for."""
    cfg, algo, state = load_learner(run_dir)
    scored = replace(cfg, **{"env.racing.rules": "carracing"})
    return {**evaluate(algo.actor, scored.env, episodes, SCORE_SEED), "step": int(state["step"])}


def stored_score(run_dir: Path) -> dict | None:
    """The score the run was given while it had its checkpoint, unless the run trained on after it (stale).

    A stopped run's checkpoint (and so its score) is of the step the signal stopped it at, past its last
    evaluation, so the test is that no log goes beyond the score's step; and, while the checkpoint is here, that the
    score was written after it."""
    path = run_dir / SCORE_FILE
    score = json.loads(path.read_text()) if path.exists() else None
    if not score:
        return None
    trained = max(last_step(run_dir), last_step(run_dir, "train.csv"))
    checkpoint = run_dir / "checkpoint.pt"
    if checkpoint.exists() and checkpoint.stat().st_mtime > path.stat().st_mtime:
        return None
    return score if score["step"] >= trained else None


def score_runs(spec: str, overrides: list[str], out_dir: str | None, seeds, episodes: int) -> Path:
    exp = load_experiment(spec, overrides, out_dir, seeds)
    lines = [f"# CarRacing-v3 score: {exp.description}", "",
             f"Each run's deterministic policy at its last checkpoint, {episodes} tracks under CarRacing-v3's rules "
             f"(scored {datetime.now(timezone.utc).isoformat(timespec='minutes')}).", "",
             "| agent | seeds | env steps (of planned) | CarRacing-v3 score (mean ± std over seeds) | "
             "last eval return | wall time per run | note |", "|---|---|---|---|---|---|---|"]
    scored, unscored = {}, {}
    for label in exp.labels:
        jobs = [j for j in exp.jobs if j.label == label and
                ((j.run_dir / "checkpoint.pt").exists() or stored_score(j.run_dir) is not None)]
        unscored[label] = [j for j in exp.jobs if j.label == label and j not in jobs and (j.run_dir / "eval.csv").exists()]
        if not jobs:
            continue
        scores = []
        for j in jobs:
            # A score of the run's last step is kept (results/ tracks the logs only, not the checkpoints).
            s = stored_score(j.run_dir)
            if s is None or len(s["returns"]) != episodes:
                s = carracing_score(j.run_dir, episodes)
                (j.run_dir / SCORE_FILE).write_text(json.dumps(
                    {"step": s["step"], "return_mean": s["return_mean"], "returns": s["returns"]}, indent=1))
            scores.append(s)
        evals = [read_csv(j.run_dir / "eval.csv")[-1] for j in jobs if (j.run_dir / "eval.csv").exists()]
        racing = jobs[0].cfg.env.racing
        note = ""
        if racing.features == "vit":
            note = (f"ViT weights {racing.vit_path}" if racing.vit_path
                    else "random-init ViT backbone (no vit_path given)")
        value = np.array([s["return_mean"] for s in scores])
        lines.append(f"| {label} | {', '.join(str(j.seed) for j in jobs)} | {min(s['step'] for s in scores)} "
                     f"(of {jobs[0].cfg.run.total_steps}) | {value.mean():.1f} ± {value.std():.1f} | "
                     f"{np.mean([e['return_mean'] for e in evals]):.1f} | "
                     f"{np.mean([e['time'] for e in evals]):.0f} s | {note} |")
        scored[label] = (jobs, scores)
    lines += goals(exp, scored) + per_run(scored, unscored=unscored)
    out = exp.out_dir / "carracing.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return out


def per_run(scored: dict, since: int = 60_000, unscored: dict | None = None) -> list[str]:
    """Each scored run's tracks, the mean return of its last RECENT evaluations (BENCHMARKS' "last 5"), its eval
    curve (return / CarRacing-v3 score of the same episodes, the critics' Q on the training batch logged at that
    step), and its Q and loss_q range over every train.csv row from `since` on; ``unscored`` (label: jobs) are runs with logs but neither a checkpoint nor a score of their last step, listed with
    their curves too."""
    out = ["", "## Per run", ""]
    unscored = unscored or {}
    for label in dict.fromkeys([*scored, *unscored]):
        jobs, scores = scored.get(label, ([], []))
        rest = unscored.get(label, [])
        for j, sc in [*zip(jobs, scores), *((j, None) for j in rest)]:
            ev = read_csv(j.run_dir / "eval.csv") if (j.run_dir / "eval.csv").exists() else []
            tr = read_csv(j.run_dir / "train.csv") if (j.run_dir / "train.csv").exists() else []
            q = {int(r["step"]): r["q"] for r in tr}
            late = [r for r in tr if r["step"] >= since]
            tracks = (f"tracks {', '.join(f'{r:.1f}' for r in sc['returns'])}" if sc is not None
                      else "not scored (no checkpoint, nor a score, of its last step)")
            recent = (f"; last {RECENT} evaluations {np.mean([r['return_mean'] for r in ev[-RECENT:]]):.1f}"
                      if ev else "")
            out.append(f"- {label} seed {j.seed}: {tracks}{recent}" + (
                f"; from {since // 1000}k steps Q {min(r['q'] for r in late):.1f}-{max(r['q'] for r in late):.1f}, "
                f"loss_q {min(r['loss_q'] for r in late):.2f}-{max(r['loss_q'] for r in late):.2f}" if late else ""))
            if ev:
                steps = [int(r["step"]) for r in ev]
                out += ["", "  | step | " + " | ".join(f"{k // 1000}k" for k in steps) + " |",
                        "  " + "|---" * (len(steps) + 1) + "|",
                        "  | return / score | " + " | ".join(
                            f"{r['return_mean']:.1f} / {r.get('carracing_score', float('nan')):.0f}" for r in ev) + " |",
                        "  | Q | " + " | ".join(f"{q[k]:.1f}" if k in q else "" for k in steps) + " |", ""]
    return out


def _evals(job) -> dict[int, float]:
    path = job.run_dir / "eval.csv"
    return {int(r["step"]): r["return_mean"] for r in read_csv(path)} if path.exists() else {}


# The asymmetric agents measured against the symmetric one at equal steps (goal: >= 0.90 on every seed).
PAIRS = (("asymmetric", "symmetric"), ("asymmetric-state-prediction", "symmetric"),
         ("asymmetric-own-encoder", "symmetric"), ("asymmetric-observation-critic", "symmetric"))
# CarRacing-v3 score goals (score, by env frames): >= 800 by 500k, and for every agent on a DINO-pretrained ViT
# (one given env.racing.vit_path) >= 700 at report 000's 300k frames.
SCORE_GOAL, PRETRAINED_VIT_GOAL = (800.0, 500_000), (700.0, 300_000)


def score_goal(cfg) -> tuple[float, int]:
    return PRETRAINED_VIT_GOAL if cfg.env.racing.features == "vit" and cfg.env.racing.vit_path else SCORE_GOAL


def equal_steps_ratio(curves: dict, a: str, b: str, seeds) -> tuple[int, float, float, dict[int, float]]:
    """``(step, a's, b's, {seed: ratio})``: the mean of each seed's last RECENT evaluations up to the last step that
    every seed of both agents reached, averaged over the seeds, and per seed the ratio of a's to b's."""
    step = min(max(set(curves[(a, s)]) & set(curves[(b, s)]), default=0) for s in seeds)
    recent = {(lab, s): float(np.mean([v for k, v in sorted(curves[(lab, s)].items()) if k <= step][-RECENT:]))
              for lab in (a, b) for s in seeds}
    per_seed = {s: recent[(a, s)] / recent[(b, s)] if recent[(b, s)] else float("nan") for s in seeds}
    mean = lambda lab: float(np.mean([recent[(lab, s)] for s in seeds]))
    return step, mean(a), mean(b), per_seed


def goals(exp, scored: dict, pairs=PAIRS) -> list[str]:
    """The issues' learning goals, from the runs as they stand."""
    out = ["", "## The goals", ""]
    for a, b in pairs:
        if a not in exp.labels or b not in exp.labels:
            continue
        seeds = sorted({j.seed for j in exp.jobs if j.label == a} & {j.seed for j in exp.jobs if j.label == b})
        curves = {(lab, j.seed): _evals(j) for lab in (a, b) for j in exp.jobs if j.label == lab and j.seed in seeds}
        common = [s for s in seeds if curves[(a, s)] and curves[(b, s)]]
        if not common:
            out.append(f"- {a} against {b}: no seed has runs of both yet.")
            continue
        step, ra, rb, per_seed = equal_steps_ratio(curves, a, b, common)
        ok = all(r >= 0.9 for r in per_seed.values())
        verdict = ("met" if ok and len(common) == len(exp.seeds) else "not met" if not ok
                   else f"not decided yet ({len(common)} of {len(exp.seeds)} seeds)")
        each = "; ".join(f"seed {s} {r:.2f}" for s, r in per_seed.items())
        out.append(f"- {a} against {b} at equal steps ({step} env steps, seeds {', '.join(map(str, common))}, mean of "
                   f"the last {RECENT} evaluations): {ra:.1f} against {rb:.1f}, "
                   f"ratio {ra / rb if rb else float('nan'):.2f} "
                   f"({each}); goal (within 10 % on every seed) {verdict}.")
    for label, (jobs, scores) in scored.items():
        target, frames = score_goal(jobs[0].cfg)
        repeat = jobs[0].cfg.env.racing.action_repeat
        seen = min(s["step"] for s in scores) * repeat
        value = float(np.mean([s["return_mean"] for s in scores]))
        verdict = ("met" if value >= target and seen <= frames else "not met" if seen >= frames
                   else "not decided yet (fewer frames so far)")
        out.append(f"- {label}: CarRacing-v3 score {value:.1f} after {seen:,} env frames (action repeat {repeat}); "
                   f"goal (>= {target:g} by {frames:,}) {verdict}.")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("spec", help="experiment file, e.g. experiments/report000-racing.yaml")
    p.add_argument("overrides", nargs="*", help="key=value for every run, e.g. run.total_steps=20000")
    p.add_argument("--seeds", nargs="+", type=int, help="train only these seeds (the tables and scores cover every run)")
    p.add_argument("--learners", nargs="+", help="train only these learners' runs (the tables cover every run)")
    p.add_argument("--jobs", type=int, help="runs at a time (default: one per CPU core)")
    p.add_argument("--out", help="folder of the runs and tables (default: the file's out_dir)")
    p.add_argument("--score-only", action="store_true", help="no training: the figure, table and scores of the runs as they are")
    p.add_argument("--score-episodes", type=int, default=5, help="CarRacing-v3-rules tracks per run")
    args = p.parse_args()
    torch.set_num_threads(1)
    try:
        if args.score_only:  # the figure and table of the runs as they stand (partial runs are marked so)
            outputs, failed = write_report(load_experiment(args.spec, args.overrides, args.out, args.seeds)), []
        else:
            outputs, failed = compare(args.spec, args.overrides, args.jobs, args.out, args.seeds, learners=args.learners)
        print(f"wrote {', '.join(str(v) for v in outputs.values())}" + (f"; {len(failed)} runs failed" if failed else ""))
        print(f"wrote {score_runs(args.spec, args.overrides, args.out, args.seeds, args.score_episodes)}")
    except ConfigError as e:
        raise SystemExit(f"error: {e}")


if __name__ == "__main__":
    main()
