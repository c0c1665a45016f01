"""best.pt: written only when an evaluation beats the best so far, atomically, loadable; ``--best`` through the CLI;
a resumed run keeps a better best; the evaluations that pick it never share an episode seed with the final test."""

import csv
import errno
import sys

import pytest
import torch
import yaml

from softac import cli
from softac.callbacks import Callback
from softac.compare import load_experiment, write_report
from softac.config import TEST_SEED, ConfigError, load_config
from softac.policy import load_learner
from softac.store import WriteError
from softac.train.checkpoint import load_checkpoint
from softac.train.evaluate import final_test_seeds, selection_seeds
from softac.train.loop import train

loop = sys.modules["softac.train.loop"]  # (softac.train is also the name of the function)


def _cfg(tmp_path, name="run", *over):
    return load_config("pendulum", [f"run.out_dir={tmp_path}", f"run.name={name}", "run.total_steps=120",
                                    "run.eval_every=30", "run.eval_episodes=2", "run.checkpoint_every=1000",
                                    "run.log_every=30", "run.progress=false", "algo.learning_starts=20",
                                    "algo.batch_size=8", "algo.hidden_sizes=[8]", "env.max_episode_steps=20", *over])


def _scripted(monkeypatch, returns):
    """Evaluations that score ``returns`` in turn (the last one again after them), recording each call's seeds."""
    calls = []

    def fake(actor, env_cfg, episodes, seed, *a, **k):
        calls.append((seed, episodes))
        r = returns[min(len(calls), len(returns)) - 1]
        return {"return_mean": float(r), "return_std": 0.0, "return_min": float(r), "return_max": float(r),
                "length_mean": 20.0, "episodes": episodes, "returns": [r] * episodes, "lengths": [20] * episodes}

    monkeypatch.setattr(loop, "evaluate", fake)
    return calls


def _best_writes(monkeypatch):
    steps = []
    real = loop.save_checkpoint

    def recording(state, path):
        if path.name == "best.pt":
            steps.append(state["step"])
        real(state, path)

    monkeypatch.setattr(loop, "save_checkpoint", recording)
    return steps


class _StopAt(Callback):
    def __init__(self, step):
        self.step = step

    def on_step(self, trainer):
        return trainer.step < self.step


def test_best_is_written_only_on_improvement_and_loads(tmp_path, monkeypatch):
    _scripted(monkeypatch, [-50, -70, -20, -20, -90])  # evaluations at steps 30, 60, 90, 120
    writes = _best_writes(monkeypatch)
    res = train(_cfg(tmp_path))
    assert writes == [30, 90]  # -70 is worse, the second -20 only ties
    best = load_checkpoint(res.run_dir / "best.pt", need=("config", "algo", "step", "eval"))
    assert best["step"] == 90 and best["eval"]["return_mean"] == -20.0 and best["policy_only"]
    assert set(best["algo"]) == {"actor"}  # the policy alone: no critics, optimisers or replay
    assert yaml.safe_load((res.run_dir / "best_eval.yaml").read_text())["step"] == 90
    assert not list(res.run_dir.glob("*.tmp"))
    cfg, algo, state = load_learner(res.run_dir, best=True)
    assert state["step"] == 90
    final = load_learner(res.run_dir)[1]
    # ... the policy of step 90, not the final one (60 more updates since)
    assert any(not torch.equal(a, b) for a, b in zip(algo.actor.parameters(), final.actor.parameters()))
    assert all(torch.equal(best["algo"]["actor"][k], v) for k, v in algo.actor.state_dict().items())


def test_a_failed_best_write_keeps_the_previous_best(tmp_path, monkeypatch):
    _scripted(monkeypatch, [-50, -10])
    real = torch.save
    calls = []

    def full_disk(obj, f, *a, **k):
        calls.append(obj.get("step"))
        if obj.get("policy_only") and obj["step"] == 60:
            f.write(b"partial")
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(obj, f, *a, **k)

    monkeypatch.setattr(torch, "save", full_disk)
    with pytest.raises(WriteError, match="best.pt: No space left on device"):
        train(_cfg(tmp_path))
    assert load_checkpoint(tmp_path / "run" / "best.pt")["step"] == 30  # whole, and the previous best
    assert not (tmp_path / "run" / "best.pt.tmp").exists()


def test_a_resumed_run_keeps_the_better_best(tmp_path, monkeypatch):
    cfg = _cfg(tmp_path)
    _scripted(monkeypatch, [-10, -40])
    train(cfg, callbacks=_StopAt(60))  # best at step 30 (-10); stopped, checkpointed at 60
    _scripted(monkeypatch, [-30, -5])  # the resumed run's evaluations at 90 and 120 (then the final one)
    writes = _best_writes(monkeypatch)
    train(cfg, resume=True)
    assert writes == [120]  # -30 did not beat the -10 of best.pt
    assert load_checkpoint(tmp_path / "run" / "best.pt", need=("eval",))["eval"]["return_mean"] == -5.0


def test_best_through_the_cli(tmp_path, monkeypatch, capsys):
    calls = _scripted(monkeypatch, [-50, -20, -30])
    run = train(_cfg(tmp_path)).run_dir
    monkeypatch.setattr(sys.modules["softac.train.evaluate"], "evaluate", lambda actor, env, episodes, seed, **k:
                        calls.append((seed, episodes)) or {"return_mean": 1.0, "return_std": 0.0, "return_min": 1.0,
                                                           "return_max": 1.0, "length_mean": 20.0,
                                                           "episodes": episodes})
    assert cli.main(["eval", str(run), "--best", "--episodes", "3"]) == 0
    assert "best policy (best.pt) at 60 env steps" in capsys.readouterr().out
    assert calls[-1] == (TEST_SEED, 3)
    # The episodes that picked it are refused as its test.
    assert cli.main(["eval", str(run), "--best", "--seed", "999999", "--episodes", "5"]) == 2
    assert "include those it was picked on (1000000..1000001)" in capsys.readouterr().err
    assert cli.main(["export", str(run), "--best"]) == 0
    assert (run / "actor-best.onnx").exists() and not (run / "actor.onnx").exists()
    (run / "best.pt").unlink()
    assert cli.main(["eval", str(run), "--best"]) == 2
    err = capsys.readouterr().err
    assert "holds no best.pt" in err and "it holds checkpoint.pt: drop --best" in err


def test_selection_and_test_seeds_are_disjoint(tmp_path, monkeypatch):
    calls = _scripted(monkeypatch, [-1])
    train(_cfg(tmp_path, "run", "run.seed=7"))
    picked = {s + k for s, n in calls for k in range(n)}
    assert picked == set(selection_seeds(7, 2)) == {1_000_007, 1_000_008}
    assert not picked & set(final_test_seeds(100))
    # The config keeps every run's selection seeds below the test's first seed.
    assert max(selection_seeds(8_999_990, 10)) == TEST_SEED - 1
    load_config("pendulum", ["run.seed=8999990", "run.eval_episodes=10"])
    with pytest.raises(ConfigError, match="would reach 10,000,000, where the final test's"):
        load_config("pendulum", ["run.seed=8999991", "run.eval_episodes=10"])


def _write(path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def test_compare_tables_give_final_and_best(tmp_path):
    spec = {"seeds": [0, 1], "out_dir": str(tmp_path / "out"),
            "learners": {"sac": {"preset": "pendulum"}}}
    (tmp_path / "exp.yaml").write_text(yaml.safe_dump({"description": "best and final", "compare": spec}))
    exp = load_experiment(str(tmp_path / "exp.yaml"), ["run.total_steps=200"])
    for job in exp.jobs:
        s = job.seed
        _write(job.run_dir / "eval.csv", [{"step": 100, "return_mean": -100.0 + 40 * s, "time": 1.0},
                                          {"step": 200, "return_mean": -300.0, "time": 2.0}])
        (job.run_dir / "best_eval.yaml").write_text(yaml.safe_dump({"step": 100, "return_mean": -100.0 + 40 * s}))
    out = write_report(exp)
    row = next(csv.DictReader(open(out["csv"])))
    assert float(row["final_return_mean"]) == -300.0 and float(row["best_return_mean"]) == -80.0
    assert float(row["best_return_std"]) == 20.0 and float(row["best_step_mean"]) == 100.0
    md = out["md"].read_text()
    assert "final eval return (mean ± std over seeds)" in md and "best policy's eval return (best.pt" in md
    # final mean ± std, its IQM and mean with their intervals over seeds, the last 5 evals, best.pt, its step
    assert "| -300.0 ± 0.0 | -300.0 [-300.0, -300.0] | -300.0 [-300.0, -300.0] | -190.0 ± 10.0 | -80.0 ± 20.0 | 100 |" in md
    assert "`softac eval RUN --best` tests it on other seeds" in md
