"""The run directory as a store nothing can destroy: --force builds before it clears, one process per run directory,
no checkpoint of NaN weights, atomic rewrites, a failed write (a real file-size limit) stops in one line, a kill
during a checkpoint write, and SIGTERM checkpointing a run that then resumes as if never stopped."""

import csv
import errno
import os
import resource
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

from softac import cli
from softac.config import load_config, save_yaml
from softac.log import CSVLog
from softac.store import LOCK, MARKER, WriteError, run_marker
from softac.train.checkpoint import load_checkpoint

TINY = ["algo.hidden_sizes=[32,32]", "algo.batch_size=32", "algo.learning_starts=200", "run.eval_every=100000",
        "run.eval_episodes=1", "run.checkpoint_every=300", "run.log_every=100", "run.progress=false",
        "buffer.capacity=10000", "algo.compile=off"]
SRC = str(Path(__file__).resolve().parents[1] / "src")


def train(*args, capsys=None):
    """``softac train pendulum TINY... ARGS`` in this process: (exit code, stderr)."""
    code = cli.main(["train", "pendulum", *TINY, *map(str, args)])
    return code, capsys.readouterr().err.strip() if capsys else ""


def files(run: Path) -> dict:
    return {p.relative_to(run): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}


def one_line(err: str, *parts: str) -> None:
    assert "\n" not in err and "Traceback" not in err and err.startswith("error: "), err
    for part in parts:
        assert part in err, err


def child(script: str, *args, **popen) -> subprocess.Popen:
    """A Python child running ``script`` (softac on its path), stdout and stderr captured as text."""
    env = {**os.environ, "PYTHONPATH": SRC, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(script), *map(str, args)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def wait_for(condition, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if proc.poll() is not None:
            raise AssertionError(f"the child ended first (exit {proc.returncode}): {proc.communicate()}")
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def test_force_builds_the_new_run_before_it_clears_the_old_and_refuses_what_is_no_run(tmp_path, capsys):
    victim = tmp_path / "victim"
    assert train("run.total_steps=300", "--run-dir", victim, capsys=capsys)[0] == 0
    before = files(victim)
    # An env that does not exist (refused as the config is built) and one whose leaves the learner cannot read
    # (refused only once the env has been probed and the learner is being built): the finished run stays whole.
    for bad, message in (("env.id=Nope-v0", "unknown env 'Nope-v0'"),
                         ("algo.actor_keys=[image]", "observation keys ['image'] not in the env's leaves")):
        code, err = train(bad, "--run-dir", victim, "--force", capsys=capsys)
        assert code == 2
        one_line(err, message)
        assert files(victim) == before
    # --force on a folder that is not a softac run deletes nothing.
    thesis = tmp_path / "p"
    thesis.mkdir()
    (thesis / "thesis.txt").write_text("x")
    code, err = train("--run-dir", thesis, "--force", capsys=capsys)
    assert code == 2
    one_line(err, "--force: ", "is not a softac run", "nothing in it was deleted")
    assert sorted(p.name for p in thesis.iterdir()) == ["thesis.txt"]
    # A good --force replaces the old run entirely, under a new run id.
    old_id = run_marker(victim)["id"]
    assert train("run.total_steps=300", "run.seed=5", "--run-dir", victim, "--force", capsys=capsys)[0] == 0
    assert load_checkpoint(victim)["config"]["run"]["seed"] == 5 and run_marker(victim)["id"] != old_id
    # A new run refused as it builds leaves no directory behind.
    code, _ = train("algo.actor_keys=[image]", "--run-dir", tmp_path / "new", capsys=capsys)
    assert code == 2 and not (tmp_path / "new").exists()


def test_force_removes_only_what_softac_wrote_and_needs_the_runs_identity(tmp_path, capsys):
    """A folder holding a config.yaml or train.csv of its own (a project, a data folder, an out_dir of runs given as
    run.name=.) is no run: --force refuses it, naming what is there, and deletes nothing."""
    project = tmp_path / "project"
    (project / "src").mkdir(parents=True)
    (project / ".git").mkdir()
    for name in ("thesis.tex", "config.yaml", "train.csv"):
        (project / name).write_text("mine")
    before = files(project)
    code, err = train("--run-dir", project, "--force", capsys=capsys)
    assert code == 2
    one_line(err, f"--force: {project} is not a softac run (it holds no {MARKER}", "nothing in it was deleted")
    assert files(project) == before and not (project / MARKER).exists()
    # A real run with the user's files put in it: refused, naming them; the run and the files stay.
    out = tmp_path / "runs"
    assert train("run.total_steps=300", f"run.out_dir={out}", "run.name=a", capsys=capsys)[0] == 0
    run = out / "a"
    (run / "images").mkdir()
    (run / "notes.txt").write_text("mine")
    kept = files(run)
    code, err = train("run.total_steps=300", "--run-dir", run, "--force", capsys=capsys)
    assert code == 2
    one_line(err, f"--force: {run} holds images/, notes.txt, which softac did not write there")
    assert files(run) == kept
    # The out_dir itself as the run directory (run.name=. before names were checked): it holds a run.
    (run / "images").rmdir()
    (run / "notes.txt").unlink()
    (out / MARKER).write_text((run / MARKER).read_text())  # even a copied identity file does not make it a run
    code, err = train("run.total_steps=300", "--run-dir", out, "--force", capsys=capsys)
    assert code == 2 and "holds .softac-run" not in err
    one_line(err, f"holds a/, which softac did not write there")
    assert load_checkpoint(run)["step"] == 300
    # A file where the run keeps a folder (tb) counts as not softac's too.
    (out / MARKER).unlink()
    (run / "tb").rename(tmp_path / "tb")
    (run / "tb").write_text("not a folder")
    code, err = train("run.total_steps=300", "--run-dir", run, "--force", capsys=capsys)
    assert code == 2
    one_line(err, "holds tb, which softac did not write there")


def test_a_run_from_before_the_identity_file_is_still_known_by_its_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    assert train("run.total_steps=300", "--run-dir", run, capsys=capsys)[0] == 0
    (run / MARKER).unlink()
    assert train("run.total_steps=300", "run.seed=4", "--run-dir", run, "--force", capsys=capsys)[0] == 0
    assert run_marker(run)["id"] and load_checkpoint(run)["config"]["run"]["seed"] == 4
    # The identity is the run's: a resume keeps it.
    first = run_marker(run)["id"]
    assert cli.main(["train", "--resume", str(run), "run.total_steps=400"]) == 0
    assert run_marker(run)["id"] == first


def test_a_run_file_that_is_a_folder_or_a_run_folder_that_is_a_file_is_one_line(tmp_path, capsys):
    run = tmp_path / "run"
    assert train("run.total_steps=300", "--run-dir", run, capsys=capsys)[0] == 0
    (run / "train.csv").unlink()
    (run / "train.csv").mkdir()
    assert cli.main(["train", "--resume", str(run), "run.total_steps=400"]) == 2
    one_line(capsys.readouterr().err.strip(), f"{run / 'train.csv'} is a directory where the run keeps its train.csv")
    (run / "train.csv").rmdir()
    import shutil
    shutil.rmtree(run / "tb")
    (run / "tb").write_text("x")
    assert cli.main(["train", "--resume", str(run), "run.total_steps=400"]) == 2
    one_line(capsys.readouterr().err.strip(), f"{run / 'tb'} is a file where the run keeps its tb/ folder")
    assert load_checkpoint(run)["step"] == 300


def test_bad_run_directories_and_resumes_are_one_line_and_change_nothing(tmp_path, capsys):
    run = tmp_path / "run"
    assert train("run.total_steps=300", "--run-dir", run, capsys=capsys)[0] == 0
    before = files(run)
    (tmp_path / "afile").write_text("x")
    cases = [(["train", "pendulum", *TINY, "--run-dir", tmp_path / "afile"], ["is a file, not a directory"]),
             (["train", "pendulum", *TINY, "--run-dir", tmp_path / "afile" / "sub"], ["cannot make run directory"]),
             (["train", "--resume", run, "--run-dir", tmp_path / "elsewhere"], ["but --run-dir names"]),
             (["train", "--resume", run, "run.total_steps=200"], ["run.total_steps=200 is below the step", "(300)"])]
    for argv, parts in cases:
        assert cli.main(list(map(str, argv))) == 2
        one_line(capsys.readouterr().err.strip(), *parts)
    assert files(run) == before and not (tmp_path / "elsewhere").exists()
    # A crafted checkpoint without its step: one line naming what is missing, for resume and for eval.
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    del state["step"]
    torch.save(state, tmp_path / "crafted.pt")
    crafted = tmp_path / "crafted"
    crafted.mkdir()
    (crafted / "checkpoint.pt").write_bytes((tmp_path / "crafted.pt").read_bytes())
    (crafted / "config.yaml").write_bytes((run / "config.yaml").read_bytes())
    for argv in (["train", "--resume", crafted], ["eval", tmp_path / "crafted.pt"]):
        assert cli.main(list(map(str, argv))) == 2
        one_line(capsys.readouterr().err.strip(), "lacks 'step'")


def test_resume_uses_the_checkpoints_config_where_config_yaml_is_damaged(tmp_path, capsys):
    run = tmp_path / "run"
    assert train("run.total_steps=300", "--run-dir", run, capsys=capsys)[0] == 0
    good = (run / "config.yaml").read_text()
    (run / "config.yaml").write_text(good[: len(good) // 3] + "\n  - [unclosed")
    assert cli.main(["train", "--resume", str(run), "run.total_steps=400"]) == 0
    err = capsys.readouterr().err
    assert "config.yaml is unreadable" in err and "resuming with the config kept in" in err
    assert load_checkpoint(run)["step"] == 400
    assert load_config(str(run / "config.yaml")).run.total_steps == 400  # rewritten from the checkpoint's
    (run / "config.yaml").unlink()
    assert cli.main(["train", "--resume", str(run), "run.total_steps=500"]) == 0
    assert "config.yaml is missing" in capsys.readouterr().err and (run / "config.yaml").exists()


def test_nan_weights_stop_the_run_and_the_last_good_checkpoint_stays(tmp_path, monkeypatch):
    """An update that writes NaN after computing finite losses (what lr=inf does): the loss check cannot see it at
    the step it happens, the check of the weights at the checkpoint does."""
    from softac.algos.sac import SACLearner

    real, calls = SACLearner.update, []

    def update(self, batch):
        metrics = real(self, batch)
        calls.append(1)
        if len(calls) == 101:  # the update at step 300 (updates run from step 200), the checkpoint's step
            with torch.no_grad():
                next(self.actor.parameters()).view(-1)[0] = float("nan")
        return metrics

    monkeypatch.setattr(SACLearner, "update", update)
    run = tmp_path / "nan"
    with pytest.raises(SystemExit) as stopped:
        cli.main(["train", "pendulum", *TINY, "run.checkpoint_every=100", "--run-dir", str(run)])
    message = str(stopped.value.code)
    assert message.startswith("error: the learner's state holds NaN or inf at step 300 (first in actor.") \
        and "the last good checkpoint (step 200)" in message and "\n" not in message
    state = load_checkpoint(run)
    assert state["step"] == 200
    assert all(torch.isfinite(t).all() for t in state["algo"]["actor"].values())
    assert not (run / "checkpoint.pt.tmp").exists()


def test_the_finite_check_names_the_first_bad_tensor_and_is_not_fooled_by_a_large_sum():
    from softac.train.loop import first_non_finite

    assert first_non_finite({"w": torch.full((10,), 3e38), "step": 5, "lr": 1e-3}) is None  # the sum overflows
    bad = torch.zeros(4)
    bad[2] = float("-inf")
    state = {"actor": {"w": torch.ones(3)}, "opt": {"state": {0: {"exp_avg": bad}}}}
    assert first_non_finite(state) == "opt.state.0.exp_avg"
    assert first_non_finite({"log_alpha": torch.tensor(float("nan"))}) == "log_alpha"
    assert first_non_finite({"gamma": float("nan")}) == "gamma"


def test_failed_rewrites_keep_the_previous_file_and_leave_no_temporary(tmp_path, monkeypatch):
    """config.yaml and the CSVs (a new column, a resume's truncation) go through write-fsync-rename: a write that
    fails (ENOSPC at the fsync, as a full disk gives) keeps the old bytes and removes the temporary file."""
    cfg = load_config("pendulum")
    save_yaml(cfg, tmp_path / "config.yaml")
    log = CSVLog(tmp_path / "train.csv")
    log.write({"step": 100, "a": 1.0})
    log.write({"step": 200, "a": 2.0})
    saved = {p: p.read_bytes() for p in tmp_path.iterdir()}

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    for write in (lambda: save_yaml(load_config("pendulum", ["run.seed=3"]), tmp_path / "config.yaml"),
                  lambda: log.write({"step": 300, "a": 3.0, "loss_q": 0.5}), lambda: log.truncate_after(100)):
        with pytest.raises(WriteError, match=r"cannot write .*: No space left on device \(errno 28\)"):
            write()
        assert {p: p.read_bytes() for p in tmp_path.iterdir()} == saved
    monkeypatch.undo()
    log.write({"step": 300, "a": 3.0, "loss_q": 0.5})  # the widened file, rewritten whole
    assert [r["loss_q"] for r in csv.DictReader(open(tmp_path / "train.csv"))] == ["", "", "0.5"]


FILE_SIZE_LIMIT = """
    import resource, signal, sys
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # past the limit a write fails with EFBIG instead of killing us
    limit = int(sys.argv[1])
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
    from softac.cli import main
    sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.skipif(not hasattr(resource, "RLIMIT_FSIZE") or not hasattr(signal, "SIGXFSZ"),
                    reason="needs a per-process file-size limit")
def test_a_checkpoint_that_does_not_fit_stops_the_run_in_one_line(tmp_path, capsys):
    """A real limit: the checkpoint with the replay in it is larger than the file-size limit lets any file grow."""
    run = tmp_path / "run"
    assert train("run.total_steps=300", "--run-dir", run, capsys=capsys)[0] == 0
    small = (run / "checkpoint.pt").read_bytes()
    # The step-600 checkpoint holds 600 transitions besides (~17 kB): it cannot be written under this limit.
    proc = child(FILE_SIZE_LIMIT, len(small) + 8000, "train", "--resume", run, "run.total_steps=600",
                 "buffer.save_with_checkpoint=true")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, (out, err)
    one_line(err.strip(), f"cannot write {run / 'checkpoint.pt'}: File too large (errno 27)",
             "the run stopped at step 600 and the checkpoint of step 300 is kept")
    assert (run / "checkpoint.pt").read_bytes() == small and not (run / "checkpoint.pt.tmp").exists()
    assert cli.main(["train", "--resume", str(run), "run.total_steps=600", "buffer.save_with_checkpoint=true"]) == 0
    assert load_checkpoint(run)["step"] == 600


SLOW_CHECKPOINT = """
    import sys, time
    import torch
    real, calls = torch.save, []

    def slow_save(obj, f):  # the second checkpoint: half its bytes on disk, then a long pause, as a slow disk's
        calls.append(1)
        if len(calls) < 2:
            return real(obj, f)
        import io
        buf = io.BytesIO()
        real(obj, buf)
        f.write(buf.getvalue()[: len(buf.getvalue()) // 2])
        f.flush()
        print("writing", flush=True)
        time.sleep(600)

    torch.save = slow_save
    from softac.cli import main
    sys.exit(main(sys.argv[1:]))
"""


def test_a_kill_during_a_checkpoint_write_keeps_a_checkpoint_that_loads_and_resumes(tmp_path, capsys):
    run = tmp_path / "run"
    proc = child(SLOW_CHECKPOINT, "train", "pendulum", *TINY, "run.total_steps=900", "--run-dir", run)
    try:
        for line in proc.stdout:
            if line.strip() == "writing":
                break
        else:
            raise AssertionError(f"the child ended first: {proc.communicate()}")
        assert (run / "checkpoint.pt.tmp").stat().st_size > 0
        proc.kill()  # SIGKILL: no handler runs, the half-written file stays
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert load_checkpoint(run)["step"] == 300  # the previous checkpoint, whole
    # The kernel dropped the dead process's lock; the resumed run removes the partial file and goes on.
    assert cli.main(["train", "--resume", str(run)]) == 0
    assert load_checkpoint(run)["step"] == 900 and not (run / "checkpoint.pt.tmp").exists()


def test_one_process_per_run_directory_and_sigterm_checkpoints_where_it_stops(tmp_path, capsys):
    run = tmp_path / "run"
    proc = child("import sys; from softac.cli import main; sys.exit(main(sys.argv[1:]))",
                 "train", "pendulum", *TINY, "run.total_steps=1000000", "--run-dir", run)
    try:
        wait_for(lambda: (run / "checkpoint.pt").exists(), proc)  # the loop is running
        assert (run / LOCK).read_text().strip() == str(proc.pid)
        config = (run / "config.yaml").read_bytes()
        for extra in (["--resume"], ["--force"], []):
            code, err = train("run.total_steps=1000000", "--run-dir", run, *extra, capsys=capsys)
            assert code == 2
            one_line(err, f"run directory {run} is in use by process {proc.pid}")
        assert cli.main(["train", "--resume", str(run)]) == 2
        one_line(capsys.readouterr().err.strip(), f"in use by process {proc.pid}")
        assert (run / "config.yaml").read_bytes() == config  # the refused runs wrote nothing
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err and err.strip().startswith("interrupted by SIGTERM at step "), err
    step = int(err.split("at step ")[1].split(":")[0])
    assert load_checkpoint(run)["step"] == step and step > 300
    assert cli.main(["train", "--resume", str(run), f"run.total_steps={step + 100}"]) == 0
    steps = [r["step"] for r in csv.DictReader(open(run / "train.csv"))]
    assert steps == [str(s) for s in range(100, step + 101, 100)] + ([] if step % 100 == 0 else [str(step + 100)])


def test_a_run_stopped_by_sigterm_between_checkpoints_resumes_as_if_never_stopped(tmp_path, monkeypatch, capsys):
    """SIGTERM at step 250 (between the checkpoints at 0 and 300, and between log rows): the loop stops after that
    step with a checkpoint there; resumed, with the replay saved, weights and every logged number except the clock
    are the uninterrupted run's."""
    from softac.train.collector import Collector

    # Rows every 150 steps, episodes of 200: the row at 300 averages the episode that ended at 200, before the stop.
    opts = ["buffer.save_with_checkpoint=true", "run.total_steps=600", "algo.learning_starts=100", "run.log_every=150"]
    assert train(*opts, "--run-dir", tmp_path / "full", capsys=capsys)[0] == 0
    real, steps = Collector.step_wait, []

    def step_wait(self):
        steps.append(1)
        if len(steps) == 250:
            os.kill(os.getpid(), signal.SIGTERM)  # delivered now, handled by the loop's handler
        return real(self)

    monkeypatch.setattr(Collector, "step_wait", step_wait)
    code, err = train(*opts, "--run-dir", tmp_path / "cut", capsys=capsys)
    assert code == 128 + signal.SIGTERM and err.startswith("interrupted by SIGTERM at step 250: checkpoint written")
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # the handlers are put back
    monkeypatch.undo()
    assert cli.main(["train", "--resume", str(tmp_path / "cut")]) == 0
    a, b = load_checkpoint(tmp_path / "full"), load_checkpoint(tmp_path / "cut")
    assert a["step"] == b["step"] == 600 and a["updates"] == b["updates"]
    for net in ("actor", "critic", "critic_target"):
        assert all(torch.equal(a["algo"][net][k], b["algo"][net][k]) for k in a["algo"][net])
    clock = {"time", "steps_per_s"}
    for name in ("train.csv", "eval.csv", "episodes.csv"):
        rows = [[{k: v for k, v in r.items() if k not in clock} for r in csv.DictReader(open(d / name))]
                for d in (tmp_path / "full", tmp_path / "cut")]
        assert rows[0] == rows[1], name


def test_pretrain_force_keeps_the_users_own_config_in_out_dir(tmp_path, capsys):
    """`softac pretrain dino D/config.yaml out_dir=D --force`: D holds the user's config (a pretraining's, by its
    keys) and no pretraining: nothing in D is overwritten or removed."""
    import yaml

    from softac.pretrain.config import DinoConfig, to_dict

    d = tmp_path / "d"
    d.mkdir()
    mine = yaml.safe_dump({**to_dict(DinoConfig()), "arch": "tiny", "out_dir": str(d)})
    (d / "config.yaml").write_text(mine)
    (d / "images").mkdir()
    for extra in (["--force"], []):
        assert cli.main(["pretrain", "dino", str(d / "config.yaml"), f"out_dir={d}", *extra]) == 2
        one_line(capsys.readouterr().err.strip(), f"{d} exists and is not a `softac pretrain dino` run",
                 "nothing in it was changed")
        assert (d / "config.yaml").read_text() == mine and sorted(p.name for p in d.iterdir()) == ["config.yaml",
                                                                                                     "images"]


def test_a_sweep_whose_worker_was_killed_queues_its_trial_again_and_finishes(tmp_path, capsys):
    """A worker killed by SIGKILL leaves its trial RUNNING in the storage for ever (a journal storage has no
    heartbeat): the same command queues it again, goes on from its checkpoint, and finishes with each row once.
    (The kill itself, of real workers, is bench/kill_resume_soak.py's: here the trial's owner is a process that
    has ended.)"""
    optuna = pytest.importorskip("optuna")
    import socket

    import yaml

    from softac import sweep as S
    from softac.train.loop import train as train_cfg

    out = tmp_path / "sweep"
    spec = {"space": {"algo.lr_actor": {"loguniform": [1e-4, 1e-2]}}, "seeds": [0], "n_trials": 1,
            "sampler": "random", "pruner": "none", "out_dir": str(out), "storage": "journal"}
    run = {"total_steps": 200, "eval_every": 100, "eval_episodes": 1, "checkpoint_every": 100, "log_every": 100,
           "threads": 1, "progress": False}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump({"extends": "pendulum", "run": run, "buffer": {"capacity": 2000}, "sweep": spec,
                                    "algo": {"hidden_sizes": [16, 16], "batch_size": 16, "learning_starts": 100,
                                             "compile": "off"}}))
    sw = S.load_sweep(str(path))
    study = S.open_study(sw)
    trial = study.ask()  # what a worker does before its kill: take the trial, draw it, train to a checkpoint
    settings = sw.space.sample(trial)
    dead = subprocess.Popen(["true"])
    dead.wait()  # ended and reaped: its pid names no process
    trial.set_user_attr("owner", {"host": socket.gethostname(), "pid": dead.pid, "started": None})
    cfg = S.trial_config(sw, settings, 0)
    from softac.config import apply_overrides, from_dict, to_dict

    train_cfg(from_dict(apply_overrides(to_dict(cfg), [("run.total_steps", 100)])),
              run_dir=S.trial_dir(sw, 0) / "seed0")
    assert [t.state.name for t in study.get_trials()] == ["RUNNING"]
    assert S.counted(study) == 1 and not S.waiting(study)  # before: "1 running", and nothing more to do
    assert cli.main(["sweep", str(path)]) == 0  # the same command
    assert "1 interrupted queued again" in capsys.readouterr().out
    storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(out / "sweep.journal")))
    trials = optuna.load_study(study_name="tiny", storage=storage).get_trials()
    assert [t.state.name for t in trials] == ["FAIL", "COMPLETE"] and trials[1].params == trial.params
    run_dir = out / "trials" / "000" / "seed0"  # went on from its checkpoint: one row per evaluation and log step
    for log_name in ("eval.csv", "train.csv"):
        assert [r["step"] for r in csv.DictReader(open(run_dir / log_name))] == ["100", "200"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_the_runs_of_a_comparison_killed_by_sigkill_die_with_it(tmp_path):
    """Orphaned runs would hold their run directories' locks, and the next `softac compare` would report them
    FAILED: each run `softac compare` starts dies with it."""
    parent = child("""
        import sys
        from softac.compare import _popen
        proc = _popen(None, ["sleep", "60"], None, {})
        print(proc.pid, flush=True)
        import time
        time.sleep(60)
    """)
    try:
        run_pid = int(parent.stdout.readline())
        os.kill(run_pid, 0)  # running
        parent.kill()
        parent.wait(timeout=30)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                os.kill(run_pid, 0)
            except ProcessLookupError:
                break
            if Path(f"/proc/{run_pid}/stat").read_text().split(") ")[1].startswith("Z"):
                break  # dead, waiting for init to reap it
            time.sleep(0.05)
        else:
            os.kill(run_pid, signal.SIGKILL)
            raise AssertionError("the run outlived the comparison that started it")
    finally:
        if parent.poll() is None:
            parent.kill()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/PID/maps to know torch is loading")
def test_ctrl_c_while_the_command_starts_is_a_clean_exit(tmp_path):
    """SIGINT as the command imports torch (it takes seconds): the exit of an interrupted command, no traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "softac.cli", "keys"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": SRC})
    try:
        maps = Path(f"/proc/{proc.pid}/maps")
        wait_for(lambda: "libtorch_cpu" in maps.read_text(), proc, timeout=60)  # torch is being imported
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert err.strip() == "interrupted while softac was starting; nothing was run"


def test_a_second_ctrl_c_while_the_first_is_handled_is_a_clean_exit(monkeypatch, capsys):
    class Stderr:  # the second Ctrl-C arrives as the first one's message is written
        calls = 0

        def write(self, text):
            Stderr.calls += 1
            if Stderr.calls == 1:
                raise KeyboardInterrupt
            return sys.__stderr__.write(text)

        def flush(self):
            pass

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "cmd_keys", interrupted)
    monkeypatch.setattr(sys, "stderr", Stderr())
    assert cli.main(["keys"]) == 130
