"""Portable snapshots: a run's checkpoint without its replay, with its logs, continued in a new directory by a fresh
process; what it records of the resumption; damaged and foreign files refused in one line."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from softac.cli import main

TINY = ["algo.hidden_sizes=[16,16]", "algo.batch_size=16", "algo.learning_starts=100", "run.eval_every=200",
        "run.eval_episodes=1", "run.log_every=100", "run.checkpoint_every=200", "run.progress=false",
        "run.threads=1", "algo.lr_schedule=linear", "buffer.save_with_checkpoint=true"]


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_snapshot_round_trip_in_a_fresh_process(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "pendulum", "--run-dir", str(run), "run.total_steps=400", *TINY]) == 0
    out = tmp_path / "results" / "run.pt"
    out.parent.mkdir()
    assert main(["snapshot", str(run), "--out", str(out)]) == 0
    assert "at step 400" in capsys.readouterr().out
    state = torch.load(out, weights_only=True)
    assert state["buffer"] is None and state["step"] == 400 and state["snapshot"]["kind"] == "softac-snapshot"
    assert torch.load(run / "checkpoint.pt", weights_only=True)["buffer"] is not None  # the replay stays behind
    # The target critics stay behind too, and come back as copies of the critics.
    assert "critic_target" not in state["algo"] and state["snapshot"]["targets_from_online"] == ["critic_target"]
    from softac.train.snapshot import load_snapshot

    loaded = load_snapshot(out)
    for k, v in loaded["algo"]["critic"].items():
        assert torch.equal(loaded["algo"]["critic_target"][k], v)
    assert loaded["logs"]["csv"]["train.csv"] == (run / "train.csv").read_text()
    # Not over an existing file without --force; the file is untouched.
    before = out.read_bytes()
    assert main(["snapshot", str(run), "--out", str(out)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err and out.read_bytes() == before

    new = tmp_path / "elsewhere" / "run"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    done = subprocess.run([sys.executable, "-m", "softac.cli", "train", "--resume", str(out), "--run-dir", str(new),
                           "run.total_steps=800"], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "refilling it with 100 steps of the current policy" in done.stdout

    cfg = yaml.safe_load((new / "config.yaml").read_text())
    assert cfg["run"]["resumed_from_snapshot"] == [400] and cfg["run"]["total_steps"] == 800
    train = _rows(new / "train.csv")
    steps = [int(float(r["step"])) for r in train]
    assert steps == list(range(100, 900, 100))  # the snapshot's rows, then the resumed run's, none twice
    assert [r["resumed_from_snapshot"] for r in train] == [""] * 4 + ["400.0"] * 4
    old = _rows(run / "train.csv")
    assert [r["loss_q"] for r in train[:4]] == [r["loss_q"] for r in old]  # the earlier rows as the run wrote them
    # The linear learning rate goes on from the step: lr_0 (1 - t / 800) on the resumed rows, t the row's last step
    # before its env step (the rate is set at the top of each step).
    lr0 = cfg["algo"]["lr_critic"]
    for r in train[4:]:
        assert float(r["lr_critic"]) == pytest.approx(lr0 * (1 - (float(r["step"]) - 1) / 800), rel=1e-5)
    assert [int(float(r["step"])) for r in _rows(new / "eval.csv")] == [200, 400, 600, 800]
    assert (new / "best.pt").is_file() and (new / ".softac-run").is_file()
    # The resumed run itself resumes as any run does, and keeps the record.
    assert main(["train", "--resume", str(new), "run.total_steps=900"]) == 0
    assert yaml.safe_load((new / "config.yaml").read_text())["run"]["resumed_from_snapshot"] == [400]
    # A second snapshot of the resumed run adds its own step.
    again = tmp_path / "again.pt"
    assert main(["snapshot", str(new), "--out", str(again)]) == 0
    assert main(["train", "--resume", str(again), "--run-dir", str(tmp_path / "third"), "run.total_steps=1000"]) == 0
    third = yaml.safe_load((tmp_path / "third" / "config.yaml").read_text())["run"]["resumed_from_snapshot"]
    assert third == [400, 900]


def test_damaged_foreign_and_misused_snapshots_are_one_line(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "pendulum", "--run-dir", str(run), "run.total_steps=200", *TINY]) == 0
    snap = tmp_path / "snap.pt"
    assert main(["snapshot", str(run), "--out", str(snap)]) == 0
    # The final policy alone (the actor: what `softac eval` and `video` need) evaluates as its run does.
    policy = tmp_path / "policy.pt"
    assert main(["snapshot", str(run), "--policy", "--out", str(policy)]) == 0
    state = torch.load(policy, weights_only=True)
    assert state["policy_only"] and set(state["algo"]) == {"actor"} and policy.stat().st_size < snap.stat().st_size
    capsys.readouterr()
    assert main(["eval", str(policy), "--episodes", "1"]) == 0
    from_policy = capsys.readouterr().out.split(": return")[1]
    assert main(["eval", str(run), "--episodes", "1"]) == 0
    assert capsys.readouterr().out.split(": return")[1] == from_policy
    assert main(["eval", str(snap), "--episodes", "1"]) == 0  # a snapshot evaluates as its run does
    assert capsys.readouterr().out.split(": return")[1] == from_policy
    cut = tmp_path / "cut.pt"
    cut.write_bytes(snap.read_bytes()[: snap.stat().st_size // 2])
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "notes.txt").write_text("mine")
    cases = [
        (["train", "--resume", str(cut), "--run-dir", str(tmp_path / "a")], "truncated or not a softac checkpoint"),
        (["train", "--resume", str(foreign), "--run-dir", str(tmp_path / "b")], "not a softac checkpoint"),
        (["train", "--resume", str(run / "checkpoint.pt"), "--run-dir", str(tmp_path / "c")],
         "not a portable snapshot"),
        (["train", "--resume", str(snap)], "add --run-dir NEW"),
        (["train", "--resume", str(snap), "--run-dir", str(existing)], str(existing)),
        (["train", "--resume", str(snap), "--run-dir", str(tmp_path / "d"), "algo.batch_size=32"],
         "from another config"),
        (["snapshot", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x.pt")], "takes a run directory"),
        (["snapshot", str(run), "--out", str(tmp_path / "no" / "x.pt")], "does not exist"),
        (["snapshot", str(run), "--policy", "--out", str(policy)], "exists; pass --force"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, (argv, err)
    assert (existing / "notes.txt").read_text() == "mine" and sorted(p.name for p in existing.iterdir()) == ["notes.txt"]
    for name in "abcd":
        assert not (tmp_path / name).exists()


@pytest.mark.parametrize("path", ["results/hardcore/some-run.pt", "results/hardcore/some-run.config.yaml",
                                  "results/hardcore/some-run.eval.csv", "results/some-experiment/run/seed0/policy.pt",
                                  "results/some-experiment/run/seed0/tests/random-terrain.yaml"])
def test_results_keeps_what_lets_an_experiment_go_on(path):
    """What results/ promises to keep (an unfinished run's snapshot and config, a finished one's final policy and
    tests) is not ignored by git: a snapshot that only exists on its machine is lost with it."""
    root = Path(__file__).resolve().parent.parent
    if not (root / ".git").exists():
        pytest.skip("not a git checkout")
    ignored = subprocess.run(["git", "check-ignore", "-q", "--no-index", path], cwd=root).returncode == 0
    assert not ignored, f"{path} is ignored by git (results/.gitignore)"


def test_results_still_ignores_full_checkpoints():
    """A run's own checkpoint (with its replay, up to GBs) stays out of the repository."""
    root = Path(__file__).resolve().parent.parent
    if not (root / ".git").exists():
        pytest.skip("not a git checkout")
    for path in ("results/some-experiment/run/seed0/checkpoint.pt", "results/some-experiment/run/seed0/best.pt"):
        assert subprocess.run(["git", "check-ignore", "-q", "--no-index", path], cwd=root).returncode == 0, path
