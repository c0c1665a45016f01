"""softac sweep: the search space, one-line errors, resume after an interrupt, shared storage, pruning, best.yaml."""

import csv
import math
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

optuna = pytest.importorskip("optuna", reason="softac sweep needs Optuna (pip install 'softac[sweep]')")

from softac import cli  # noqa: E402
from softac.config import ConfigError, to_dict  # noqa: E402
from softac.sweep import Objective, load_sweep, open_study, parse_space, sweep  # noqa: E402
from softac.train.checkpoint import load_checkpoint  # noqa: E402

TINY = {"algo": {"hidden_sizes": [16, 16], "batch_size": 16, "learning_starts": 100, "compile": "off"},
        "buffer": {"capacity": 2000},
        "run": {"total_steps": 300, "eval_every": 100, "eval_episodes": 1, "checkpoint_every": 100, "log_every": 100,
                "threads": 1}}


def _file(tmp_path, name="tiny.yaml", **section):
    spec = {"space": {"algo.lr_actor": {"loguniform": [1e-4, 1e-2]}}, "seeds": [0], "n_trials": 3,
            "sampler": "random", "pruner": "none", "out_dir": str(tmp_path / "sweep"), **section}
    spec = {k: v for k, v in spec.items() if v is not None}
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"description": "tiny sweep", "extends": "pendulum", **TINY, "sweep": spec},
                                   sort_keys=False))
    return path


def _trials(out_dir: Path, name="tiny"):
    return optuna.load_study(study_name=name, storage=f"sqlite:///{out_dir / 'sweep.db'}").get_trials()


def _base():
    from softac.config import load_config

    return to_dict(load_config("pendulum"))


def test_space_samples_ranges_conditions_and_ties_in_order():
    space = parse_space({
        "algo.lr_actor": {"loguniform": [1e-4, 1e-3]},
        "algo.lr_critic": {"same_as": "algo.lr_actor"},
        "algo.hidden_sizes": {"choice": [[16, 16], [64, 64]]},
        "algo.learning_starts": {"int": [100, 1000], "step": 100},
        "algo.learn_alpha": {"choice": [True, False]},
        "algo.alpha": {"loguniform": [0.01, 0.5], "when": {"algo.learn_alpha": False}},
        "algo.target_entropy": {"given": "algo.hidden_sizes",
                                "cases": {"[16, 16]": {"uniform": [-3.0, -1.0]}, "[64, 64]": {"choice": [-2.0]}}},
    }, _base())
    # Optuna names a list-valued choice by its text; the setting is the list itself.
    fixed = optuna.trial.FixedTrial({"algo.lr_actor": 2e-4, "algo.hidden_sizes": "[16, 16]", "algo.learning_starts": 300,
                                     "algo.learn_alpha": False, "algo.alpha": 0.1,
                                     "algo.target_entropy|algo.hidden_sizes=[16, 16]": -2.5})
    assert space.sample(fixed) == {"algo.lr_actor": 2e-4, "algo.lr_critic": 2e-4, "algo.hidden_sizes": [16, 16],
                                   "algo.learning_starts": 300, "algo.learn_alpha": False, "algo.alpha": 0.1,
                                   "algo.target_entropy": -2.5}
    # learn_alpha true: alpha is not sampled (the config's value stays); [64, 64] takes its own case.
    fixed = optuna.trial.FixedTrial({"algo.lr_actor": 5e-4, "algo.hidden_sizes": "[64, 64]", "algo.learning_starts": 100,
                                     "algo.learn_alpha": True, "algo.target_entropy|algo.hidden_sizes=[64, 64]": -2.0})
    got = space.sample(fixed)
    assert "algo.alpha" not in got and got["algo.target_entropy"] == -2.0 and got["algo.hidden_sizes"] == [64, 64]
    assert space.keys[:2] == ["algo.lr_actor", "algo.lr_critic"] and space.conditional
    # The objective: per seed the mean of the last k evaluations, then the seeds' aggregate.
    obj = Objective(last_k=2, over_seeds="min")
    rows = [{"return_mean": v} for v in (-500.0, -300.0, -100.0)]
    assert obj.of_run(rows) == -200.0 and obj.over([-200.0, -150.0]) == -200.0


@pytest.mark.parametrize("space, message", [
    ({"algo.lr_actr": {"loguniform": [1e-4, 1e-3]}}, r"unknown key 'algo\.lr_actr': did you mean 'lr_actor'\?"),
    ({"algo.lr_actor": {"loguniform": [1e-3, 1e-3]}}, r"algo\.lr_actor: loguniform range \[0\.001, 0\.001\] is empty"),
    ({"algo.gamma": {"uniform": [0.99, 0.9]}}, r"algo\.gamma: uniform range \[0\.99, 0\.9\] is inverted"),
    ({"algo.gamma": {"uniform": [0.9, 1.5]}}, r"algo\.gamma: 1\.5 is out of range; valid: \[0\.0, 1\.0\]"),
    ({"algo.tau": {"loguniform": [0.0, 0.1]}}, r"loguniform needs 0 < low"),
    ({"algo.batch_size": {"choice": []}}, r"choice: expected a non-empty list"),
    ({"algo.batch_size": {"choise": [1, 2]}}, r"unknown 'choise': did you mean 'choice'\?"),
    ({"algo.alpha": {"uniform": [0.1, 0.2], "when": {"algo.learn_alpha": False}}},
     r"'algo\.learn_alpha' is not a key of the space listed above"),
    ({"algo.learn_alpha": {"choice": [True]}, "algo.alpha": {"uniform": [0.1, 0.2], "when": {"algo.learn_alpha": "no"}}},
     r"algo\.learn_alpha is never 'no' \(its choices: true\)"),
])
def test_bad_space_is_one_line_and_nothing_starts(tmp_path, capsys, space, message):
    path = _file(tmp_path, space=space)
    assert cli.main(["sweep", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err
    import re

    assert re.search(message, err), err
    assert not (tmp_path / "sweep").exists()  # validated before any storage or trial


def test_bad_files_storage_and_options_are_one_line(tmp_path, capsys):
    def error(*argv):
        assert cli.main(["sweep", *map(str, argv)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err, err
        return err

    (tmp_path / "exp.json").write_text("{}")
    assert "not a sweep file" in error(tmp_path / "exp.json")
    (tmp_path / "cmp.yaml").write_text(yaml.safe_dump({"compare": {"learners": {"a": {"preset": "pendulum"}}}}))
    assert "it is a comparison: `softac compare` runs it" in error(tmp_path / "cmp.yaml")
    assert "did you mean 'report004-sweep'" in error("report004-swep")
    assert "sweep.sampler: 'tpee' is not a sampler (did you mean 'tpe'?)" in error(_file(tmp_path, sampler="tpee"))
    assert "sweep.pruner: 'medain' is not a pruner (did you mean 'median'?)" in error(_file(tmp_path, pruner="medain"))
    assert "sweep.objective.metric: 'return_mena' is not valid (did you mean 'return_mean'?)" in error(
        _file(tmp_path, objective={"metric": "return_mena"}))
    assert "grid needs a finite set for algo.lr_actor" in error(_file(tmp_path, sampler="grid"))
    assert "unknown key 'sweep.n_trails': did you mean 'n_trials'?" in error(_file(tmp_path, n_trails=2))
    # A storage under a file cannot be made, even by root: one line, nothing written.
    (tmp_path / "afile").write_text("x")
    assert f"storage {tmp_path / 'afile' / 's.db'} cannot be written" in error(
        _file(tmp_path), "--storage", tmp_path / "afile" / "s.db")
    assert not (tmp_path / "sweep").exists()
    assert "does not answer (Connection refused)" in error(_file(tmp_path), "--ray", f"127.0.0.1:{_closed_port()}")
    assert not (tmp_path / "sweep").exists()


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ray_address_that_accepts_but_never_speaks_fails_within_its_timeout():
    pytest.importorskip("ray", reason="the Ray address check is part of softac[ray]")
    from softac.ray_cluster import check_answers

    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        port = listener.getsockname()[1]
        with pytest.raises(ConfigError, match=rf"^Ray address 127\.0\.0\.1:{port} does not answer \(no answer within 1 s"):
            check_answers(f"127.0.0.1:{port}", timeout=1.0)


def test_missing_optuna_or_ray_says_what_to_install(tmp_path, capsys, monkeypatch):
    path = _file(tmp_path)
    monkeypatch.setitem(sys.modules, "ray", None)
    assert cli.main(["sweep", str(path), "--ray"]) == 2
    assert capsys.readouterr().err.strip() == "error: --ray needs Ray Tune: pip install 'softac[ray]'"
    monkeypatch.setitem(sys.modules, "optuna", None)
    assert cli.main(["sweep", str(path)]) == 2
    assert capsys.readouterr().err.strip() == "error: softac sweep needs Optuna: pip install 'softac[sweep]'"
    assert not (tmp_path / "sweep").exists()


def test_interrupted_sweep_resumes_with_the_same_command_on_two_processes(tmp_path):
    path = _file(tmp_path, n_trials=3)
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "softac.cli", "sweep", str(path)]
    # Ctrl-C's SIGINT as a terminal's foreground process gets it: a test run as a background job of a shell (nohup
    # ... &, some CI runners) ignores SIGINT, and its children would inherit that and never see the interrupt.
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    checkpoint = out / "trials" / "000" / "seed0" / "checkpoint.pt"
    while not checkpoint.exists() and first.poll() is None:
        time.sleep(0.02)
    first.send_signal(signal.SIGINT)
    log = first.communicate(timeout=120)[0]
    assert first.returncode != 0 and "the same `softac sweep` command goes on with it" in log, log
    (interrupted,) = _trials(out)
    assert interrupted.state.name == "FAIL" and interrupted.user_attrs["interrupted"]
    stopped_at = load_checkpoint(out / "trials" / "000" / "seed0")["step"]
    assert 100 <= stopped_at < 300

    # The same command, now two processes sharing the storage: the interrupted trial goes on from its checkpoint.
    done = subprocess.run(cmd + ["--jobs", "2"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1 interrupted queued again" in done.stdout
    trials = _trials(out)
    finished = [t for t in trials if t.state.name == "COMPLETE"]
    workers = "".join(f"--- {p.name}\n{p.read_text()}" for p in sorted((out / "workers").glob("*.log")))
    assert len(finished) == 3 and len(trials) == 4, [(t.number, t.state.name, t.user_attrs) for t in trials] + [workers]
    (again,) = [t for t in finished if t.user_attrs.get("resumes") == 0]
    assert again.params == interrupted.params
    assert {t.user_attrs["worker"] for t in finished} == {0, 1}  # both processes ran trials
    assert sorted(p.name for p in (out / "trials").iterdir()) == sorted(
        f"{t.user_attrs.get('resumes', t.number):03d}" for t in finished)
    # The resumed run is one run: its evaluations at 100, 200, 300 in one eval.csv.
    steps = [int(float(r["step"])) for r in csv.DictReader(open(out / "trials" / "000" / "seed0" / "eval.csv"))]
    assert steps == [100, 200, 300]
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert sorted(r["status"] for r in rows) == ["complete", "complete", "complete", "interrupted"]
    assert (out / "best.yaml").exists() and (out / "objective.png").stat().st_size > 5000
    # Nothing left to do: the same command runs no trial and keeps every one.
    lines = []
    sweep(str(path), log=lines.append)
    assert "3 of 3 trials" in lines[0] and len(_trials(out)) == 4


def test_workers_that_fail_make_the_sweep_fail_with_their_last_line(tmp_path, monkeypatch, capsys):
    import softac.sweep as sweep_module

    def broken(sw, command):  # the file the workers read, made unreadable after the first process checked it
        (sw.out_dir / "sweep.yaml").write_text("sweep: 3\n")
        return sw.out_dir / "sweep.yaml"

    monkeypatch.setattr(sweep_module, "write_sweep_file", broken)
    with pytest.raises(SystemExit) as e:
        cli.main(["sweep", str(_file(tmp_path, n_trials=2)), "--jobs", "2"])
    message = str(e.value)
    assert message.startswith("error: worker 0 exited with 2 (") and "worker 1 exited with 2" in message
    assert "sweep.yaml" in message and "\n" not in message and (tmp_path / "sweep" / "sweep.md").exists()


def test_a_process_that_joins_a_running_sweep_draws_other_settings(tmp_path):
    from softac.sweep import worker_sampler

    sw = load_sweep(str(_file(tmp_path, start_with=[{"algo.lr_actor": 1e-3}])))
    first = worker_sampler(sw)  # the first process: trial 0 (start_with) waits, nothing runs
    study = open_study(sw)
    study.ask()  # trial 0 runs; a second process joins now, with as many trials in the storage
    second = worker_sampler(sw)
    draws = [open_study(sw, sampler).ask().suggest_float("algo.lr_actor", 1e-4, 1e-2, log=True)
             for sampler in (first, second)]
    assert draws[0] != draws[1]


def test_processes_ask_for_trials_in_turn_so_one_queued_trial_goes_to_one(tmp_path, monkeypatch):
    # SQLite has no row locks: two workers asking at once could both take the one queued trial. A worker asks only
    # in its turn, and hands the turn on as soon as its trial is its own.
    import fcntl
    import threading

    import softac.sweep as S

    training, done = threading.Event(), threading.Event()

    def run_trial(sweep, trial, threads=None, worker=0):
        training.set()
        assert done.wait(30)
        return 0.0

    monkeypatch.setattr(S, "run_trial", run_trial)
    sw = load_sweep(str(_file(tmp_path, n_trials=1, start_with=[{"algo.lr_actor": 1e-3}])))
    open_study(sw)  # trial 0 (start_with) waits in the queue
    other = S.ask_turn(sw)
    other.acquire()  # another process is asking
    worker = threading.Thread(target=S.run_worker, args=(sw, 1), kwargs={"log": lambda line: None})
    worker.start()
    assert not training.wait(1.0)
    assert [t.state.name for t in _trials(sw.out_dir)] == ["WAITING"]  # this worker waits its turn
    other.release()
    assert training.wait(30)
    with open(other.path) as f:  # the turn is free again while the trial trains
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    assert [t.state.name for t in _trials(sw.out_dir)] == ["RUNNING"]
    done.set()
    worker.join(timeout=30)
    assert [t.state.name for t in _trials(sw.out_dir)] == ["COMPLETE"]


def test_a_bad_trial_is_pruned_keeps_its_checkpoint_and_best_yaml_trains(tmp_path, capsys):
    # Episodes of 20 steps score far above episodes of 200 (a pendulum's return is a sum of per-step costs),
    # so the third trial's first evaluation is far below the median of the first two: it is pruned there.
    path = _file(tmp_path, space={"env.max_episode_steps": {"choice": [20, 200]}},
                 start_with=[{"env.max_episode_steps": n} for n in (20, 20, 200)],
                 pruner={"name": "median", "startup_trials": 2, "warmup_steps": 0})
    lines = []
    out = sweep(str(path), log=lines.append)
    trials = _trials(tmp_path / "sweep")
    assert [t.state.name for t in trials] == ["COMPLETE", "COMPLETE", "PRUNED"], lines
    pruned = trials[2]
    assert pruned.user_attrs["pruned_at"] == 100 and pruned.params == {"env.max_episode_steps": 200}
    run = tmp_path / "sweep" / "trials" / "002" / "seed0"
    assert load_checkpoint(run)["step"] == 100  # stopped at the evaluation that pruned it, checkpoint kept
    assert [int(float(r["step"])) for r in csv.DictReader(open(run / "eval.csv"))] == [100]
    assert any(line.startswith("trial 2: pruned at step 100") for line in lines)
    rows = {r["trial"]: r for r in csv.DictReader(open(out["csv"]))}
    assert rows["2"]["status"] == "pruned" and rows["2"]["pruned_at"] == "100" and rows["2"]["objective"] == "nan"
    assert math.isclose(float(rows["0"]["objective"]), trials[0].value)
    assert "| 2 | pruned | — | 200 |" in out["md"].read_text()

    # The best config is a preset `softac train` runs as is.
    best = yaml.safe_load(out["best"].read_text())
    assert best["env"]["max_episode_steps"] == 20 and best["description"].startswith("Best of sweep tiny: trial 0")
    assert cli.main(["train", str(out["best"]), "--run-dir", str(tmp_path / "best")]) == 0
    trained = yaml.safe_load((tmp_path / "best" / "config.yaml").read_text())
    assert trained["env"]["max_episode_steps"] == 20 and trained["run"]["total_steps"] == 300
    assert "final eval: return" in capsys.readouterr().out


def test_grid_sampler_on_a_journal_storage_and_a_changed_sweep_is_refused(tmp_path, capsys):
    path = _file(tmp_path, space={"algo.batch_size": {"choice": [8, 16]}}, sampler="grid", storage="journal",
                 n_trials=None)
    sw = load_sweep(str(path))
    assert (sw.n_trials, sw.max_total_trials) == (2, 2)  # the grid's size
    sweep(str(path), log=lambda line: None)
    assert (tmp_path / "sweep" / "sweep.journal").exists() and not (tmp_path / "sweep" / "sweep.db").exists()
    study = open_study(sw, heartbeat=False)
    assert sorted(t.params["algo.batch_size"] for t in study.trials) == [8, 16]
    assert all(t.state.name == "COMPLETE" for t in study.trials)
    # Another space over the same storage: refused, and the trials stay.
    changed = _file(tmp_path, space={"algo.batch_size": {"choice": [8, 32]}}, sampler="grid", storage="journal")
    assert cli.main(["sweep", str(changed)]) == 2
    err = capsys.readouterr().err
    assert "holds study 'tiny' of another sweep (its space was" in err and "nothing was changed" in err
    assert len(open_study(sw, heartbeat=False).trials) == 2
