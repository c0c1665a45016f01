"""The command line end to end on a tiny run: train -> eval -> plot -> video, and presets."""

from dataclasses import dataclass

import pytest

from softac.cli import main


@dataclass
class Done:
    returncode: int
    stdout: str
    stderr: str


@pytest.fixture
def softac(capsys, monkeypatch):
    """Runs ``softac ARGS`` in this process (the subprocess path is covered in test_config)."""
    def run(*args, cwd):
        monkeypatch.chdir(cwd)
        code = main([str(a) for a in args])
        out = capsys.readouterr()
        return Done(code, out.out, out.err)
    return run


def test_train_eval_plot_video(tmp_path, softac):
    tiny = ["algo.hidden_sizes=[16,16]", "algo.batch_size=16", "algo.learning_starts=100", "run.total_steps=400",
            "run.eval_every=200", "run.eval_episodes=1", "run.progress=false", "buffer.capacity=1000"]
    for seed in (0, 1):
        p = softac("train", "pendulum", *tiny, f"run.seed={seed}", "--run-dir", tmp_path / f"run{seed}", cwd=tmp_path)
        assert p.returncode == 0, p.stderr
        assert "final eval: return" in p.stdout
    run = tmp_path / "run0"
    for f in ("config.yaml", "checkpoint.pt", "train.csv", "eval.csv", "episodes.csv", "final_eval.txt"):
        assert (run / f).exists(), f
    assert any((run / "tb").iterdir())

    p = softac("eval", run, "--episodes", 3, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "over 3 episodes" in p.stdout and "±" in p.stdout and "min" in p.stdout

    p = softac("plot", tmp_path / "run0", tmp_path / "run1", "--out", tmp_path / "curves.png", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "curves.png").read_bytes()[:4] == b"\x89PNG"

    p = softac("video", run, "--out", tmp_path / "policy.gif", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "policy.gif").read_bytes()[:3] == b"GIF"

    p = softac("eval", tmp_path / "nowhere", cwd=tmp_path)
    assert p.returncode == 2 and "no checkpoint" in p.stderr


def test_presets_lists_one_line_each(tmp_path, softac):
    p = softac("presets", cwd=tmp_path)
    assert p.returncode == 0
    lines = p.stdout.strip().splitlines()
    assert any(line.startswith("pendulum ") for line in lines)
    assert all(len(line.split(None, 1)) == 2 for line in lines)  # name and description


def test_python_api_matches_cli():
    from softac import SAC, SACConfig, train  # noqa: F401  the public API

    assert SACConfig().aggregation == "min" and SACConfig().n_critics == 2


def test_overrides_may_follow_the_flags(capsys):
    from softac.cli import parse_args

    args = parse_args(["compare", "experiments/report000-racing.yaml", "run.seed=1", "--jobs", "1",
                       "run.total_steps=5000", "--seeds", "2"])
    assert (args.overrides, args.jobs, args.seeds) == (["run.seed=1", "run.total_steps=5000"], 1, [2])
    assert parse_args(["train", "pendulum", "--run-dir", "r", "algo.batch_size=64"]).overrides == ["algo.batch_size=64"]
    # after a list option too, where argparse would take them for seeds or learners; a one-value option keeps its value
    args = parse_args(["compare", "x.yaml", "--seeds", "0", "1", "run.total_steps=5", "--learners", "a", "b",
                       "run.threads=2", "--out-dir", "d=1"])
    assert (args.seeds, args.learners, args.out_dir) == ([0, 1], ["a", "b"], "d=1")
    assert args.overrides == ["run.total_steps=5", "run.threads=2"]
    for bad in (["compare", "x.yaml", "--jobs", "1", "--nope"], ["compare", "x.yaml", "--jobs", "1", "stray"],
                ["presets", "run.seed=1"]):
        with pytest.raises(SystemExit):
            parse_args(bad)
        assert "unrecognized arguments" in capsys.readouterr().err


def test_presets_lists_the_sweeps_and_train_sends_a_sweep_to_softac_sweep(capsys):
    from softac.cli import main

    assert main(["presets"]) == 0
    lines = capsys.readouterr().out.splitlines()
    sweep = [line for line in lines if line.startswith("report004-sweep ")]
    assert len(sweep) == 1 and "(softac sweep)" in sweep[0]
    assert main(["train", "experiments/sweeps/report004-sweep.yaml"]) == 2
    err = capsys.readouterr().err.strip()
    assert "is a sweep of many runs: `softac sweep experiments/sweeps/report004-sweep.yaml`" in err and "\n" not in err
