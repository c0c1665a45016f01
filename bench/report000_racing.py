"""Report 000's experiment: each agent x each seed trained with ``softac.train``, then figure 10 and a table.

The experiment file's ``compare:`` section (learners, seeds, overrides, out_dir) is the one
``softac compare`` reads; this script adds what racing needs beside it: the CarRacing-v3 score.

    .venv/bin/python bench/report000_racing.py experiments/report000-racing.yaml [key=value ...]
        --agents symmetric asymmetric --seeds 0 --out DIR [--force] [--score-episodes 5]

Every run is an ordinary run directory (``softac eval|plot|export|inspect`` work on it). A run that
already finished is not trained again (``--force`` retrains). After training, each run's final
deterministic policy is also scored with CarRacing-v3's own rules (``env.kwargs.rules=carracing``:
its reward and its endings), so the table compares with published CarRacing-v3 scores. Writes
``OUT/figure10.png`` (eval return against env steps and against training wall time, mean ± std over
seeds, as report 000's figure 10) and ``OUT/table.md``.
"""

from __future__ import annotations

import argparse
import json
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from softac.config import ConfigError, load_config, load_raw, replace
from softac.plot import plot_runs
from softac.policy import load_learner
from softac.train.evaluate import evaluate
from softac.train.loop import train

SCORE_SEED = 20_000_000  # CarRacing-v3 scoring tracks never overlap training or evaluation seeds


def carracing_score(run_dir: Path, episodes: int) -> dict:
    cfg, algo, _ = load_learner(run_dir)
    scored = replace(cfg, **{"env.kwargs": {**cfg.env.kwargs, "rules": "carracing"}})
    return evaluate(algo.actor, scored.env, episodes, SCORE_SEED)


def _pairs(over) -> list:
    """Overrides given as a mapping ``{dotted.key: value}`` or a list of ``key=value`` strings."""
    if over is None:
        return []
    if isinstance(over, dict):
        return list(over.items())
    if isinstance(over, list) and all(isinstance(o, str) for o in over):
        return list(over)
    raise ConfigError(f"overrides: expected a mapping {{key: value}} or a list of 'key=value', got {over!r}")


def run_all(spec_path: str, overrides: list[str], agents=None, seeds=None, force: bool = False,
            out_dir: str | None = None, score_episodes: int = 5) -> Path:
    exp = load_raw(spec_path).get("compare")
    if not isinstance(exp, dict) or not isinstance(exp.get("learners"), dict):
        raise ConfigError(f"{spec_path}: expected a 'compare:' section with 'learners' (name: {{preset: ...}}) and 'seeds'")
    learners = exp["learners"]
    out = Path(out_dir or exp.get("out_dir", "runs/report000-racing"))
    chosen = agents or list(learners)
    unknown = [a for a in chosen if a not in learners]
    if unknown:
        raise ConfigError(f"--agents: unknown {unknown}; valid: {', '.join(learners)}")
    runs: dict[str, list[Path]] = {}
    for agent in chosen:
        spec = learners[agent]
        if not isinstance(spec, dict) or "preset" not in spec:
            raise ConfigError(f"{spec_path}: compare.learners.{agent}: expected {{preset: ..., overrides: ...}}")
        for seed in seeds if seeds is not None else exp.get("seeds", [0]):
            name = f"{agent}__seed{seed}"
            every = [*_pairs(exp.get("overrides")), *_pairs(spec.get("overrides")), *overrides]
            cfg = load_config(spec["preset"], [*every, ("run.seed", seed), ("run.out_dir", str(out)), ("run.name", name)])
            run_dir = out / name
            result = run_dir / "result.json"
            if force or not result.exists():
                started = datetime.now(timezone.utc).isoformat(timespec="seconds")
                res = train(cfg, force=True, run_dir=run_dir)
                score = carracing_score(run_dir, score_episodes)
                note = ""
                if cfg.env.kwargs.get("features") == "vit" and cfg.env.kwargs.get("vit_path") is None:
                    note = "random-init ViT backbone (no vit_path given)"
                result.write_text(json.dumps({
                    "agent": agent, "seed": seed, "preset": spec["preset"], "started": started,
                    "steps": res.steps, "wall_time_s": res.wall_time, "steps_per_s": res.steps_per_second,
                    "eval_return": res.final_eval["return_mean"], "carracing_score": score["return_mean"],
                    "carracing_scores": score["returns"], "note": note,
                    "overrides": [o if isinstance(o, str) else f"{o[0]}={o[1]}" for o in every]}, indent=1))
            runs.setdefault(agent, []).append(run_dir)
            print(f"{name}: {json.loads(result.read_text())}")
    all_dirs = [d for ds in runs.values() for d in ds]
    fig = plot_runs(all_dirs, out / "figure10.png", "Report 000 fig. 10: eval return against env steps and wall time")
    lines = ["| agent | seeds | env steps | wall time (s) | steps/s | eval return | CarRacing-v3 score | note |",
             "|---|---|---|---|---|---|---|---|"]
    for agent, dirs in runs.items():
        rs = [json.loads((d / "result.json").read_text()) for d in dirs]
        ret, score = np.array([r["eval_return"] for r in rs]), np.array([r["carracing_score"] for r in rs])
        lines.append(f"| {agent} | {', '.join(str(r['seed']) for r in rs)} | {rs[0]['steps']} | "
                     f"{np.mean([r['wall_time_s'] for r in rs]):.0f} | {np.mean([r['steps_per_s'] for r in rs]):.1f} | "
                     f"{ret.mean():.1f} ± {ret.std():.1f} | {score.mean():.1f} ± {score.std():.1f} | {rs[0]['note']} |")
    (out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {fig} and {out / 'table.md'}")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("spec", help="experiment file, e.g. experiments/report000-racing.yaml")
    p.add_argument("overrides", nargs="*", help="key=value for every run, e.g. run.total_steps=20000")
    p.add_argument("--agents", nargs="+", help="a subset of the experiment's agents")
    p.add_argument("--seeds", nargs="+", type=int, help="a subset of seeds")
    p.add_argument("--force", action="store_true", help="retrain runs that already finished")
    p.add_argument("--out", help="folder of the runs, the figure and the table (default: the file's out_dir)")
    p.add_argument("--score-episodes", type=int, default=5, help="CarRacing-v3-rules episodes scoring each final policy")
    args = p.parse_args()
    torch.set_num_threads(1)
    try:
        run_all(args.spec, args.overrides, args.agents, args.seeds, args.force, args.out, args.score_episodes)
    except ConfigError as e:
        raise SystemExit(f"error: {e}")


if __name__ == "__main__":
    main()
