"""softac compare: parallel runs, the table and plot, resume skipping finished runs, and one-line errors."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from softac import cli
from softac.compare import _markdown, compare, last_step, load_experiment, write_report
from softac.config import ConfigError

TINY = {"run.eval_every": 150, "run.eval_episodes": 1, "run.checkpoint_every": 150, "run.log_every": 150,
        "buffer.capacity": 5000}


def _experiment(tmp_path, **extra):
    spec = {"seeds": [0, 1], "threshold": -1e9, "out_dir": str(tmp_path / "out"), "overrides": TINY,
            "learners": {"sarsa": {"preset": "mountaincar-sarsa", "overrides": {"env.id": "Pendulum-v1"}},
                         "td3": {"preset": "pendulum-td3", "overrides": ["algo.hidden_sizes=[16,16]",
                                                                         "algo.learning_starts=100",
                                                                         "algo.batch_size=16"]}}}
    spec.update(extra)
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump({"description": "tiny comparison", "compare": spec}))
    return path


def test_runs_in_parallel_writes_the_table_and_resumes(tmp_path):
    path = _experiment(tmp_path)
    lines = []
    out, failed = compare(str(path), ["run.total_steps=300"], jobs=2, log=lines.append)
    assert not failed, lines
    # Two processes at a time: the second run starts before the first one is done.
    assert lines[1].startswith("start") and lines[2].startswith("start")
    # Seed by seed: both learners' seed 0 first, so a comparison stopped part-way can already compare them.
    assert [m.split()[1] for m in lines if m.startswith("start")] == ["sarsa__seed0", "td3__seed0",
                                                                      "sarsa__seed1", "td3__seed1"]
    rows = list(csv.DictReader(open(out["csv"])))
    assert [r["learner"] for r in rows] == ["sarsa", "td3"]
    assert all(r["seeds"] == "2" and r["env_steps"] == "300" and float(r["steps_per_s"]) > 0 for r in rows)
    assert all(r["reached"] == "2/2" and float(r["steps_to_threshold"]) == 150 for r in rows)
    md = out["md"].read_text()
    assert "| sarsa | sarsa | 2 | 300 |" in md and "±" in md
    assert out["png"].stat().st_size > 10_000 and out["training_png"].stat().st_size > 10_000
    # Each learner's own losses, by name: SARSA's TD error, TD3's critic and actor losses.
    assert rows[0]["final_loss_td"] and not rows[0]["final_loss_q"] and rows[1]["final_loss_q"]
    assert "loss_td " in md and "loss_q " in md and "loss_pi " in md
    for job in load_experiment(str(path), ["run.total_steps=300"]).jobs:
        config = yaml.safe_load(open(job.run_dir / "config.yaml"))
        assert config["run"]["threads"] == 1 and config["run"]["seed"] == job.seed

    # Nothing left to do: every run is skipped.
    lines.clear()
    compare(str(path), ["run.total_steps=300"], jobs=2, log=lines.append)
    assert lines[1] == "4 of 4 runs already finished, skipped" and not any(m.startswith("start") for m in lines)
    # A finished run kept by its logs alone (results/ tracks no checkpoints) stays finished and in the table.
    for job in load_experiment(str(path), ["run.total_steps=300"]).jobs:
        if job.seed == 1:
            (job.run_dir / "checkpoint.pt").unlink()
    lines.clear()
    out, _ = compare(str(path), ["run.total_steps=300"], jobs=2, log=lines.append)
    assert lines[1] == "4 of 4 runs already finished, skipped"
    assert all(r["seeds"] == "2" for r in csv.DictReader(open(out["csv"])))
    # ... and a longer comparison refuses to start them over, before anything runs.
    with pytest.raises(ConfigError, match=r"^sarsa__seed1 \(300 steps\), td3__seed1 \(300 steps\) finished and kept no checkpoint"):
        compare(str(path), ["run.total_steps=450"], jobs=2, log=lines.append)
    assert all(last_step(j.run_dir) == 300 for j in load_experiment(str(path), ["run.total_steps=300"]).jobs)

    # A longer comparison continues each run from its checkpoint instead of starting over.
    lines.clear()
    out, failed = compare(str(path), ["run.total_steps=450"], jobs=2, seeds=[0], log=lines.append)
    assert not failed and sum("(resume)" in m for m in lines) == 2
    # The table still has seed 1 (at 300 steps) beside seed 0 (at 450): a seed run on its own joins the table.
    assert all(r["env_steps"] == "300" and r["env_steps_max"] == "450" and r["seeds"] == "2"
               for r in csv.DictReader(open(out["csv"])))
    assert "| sarsa | sarsa | 2 | 300-450 of 450 (partial) |" in out["md"].read_text()

    # One learner at a time: only its runs start, and the table still has both learners.
    lines.clear()
    out, failed = compare(str(path), ["run.total_steps=600"], jobs=2, seeds=[0], log=lines.append, learners=["td3"],
                          status_every=0.0)
    assert not failed and [m for m in lines if m.startswith("start")] == ["start td3__seed0 (resume)"]
    # With status_every=0 every poll says where the running job is.
    assert any(m.startswith("running: td3__seed0: ") and " / 600 steps" in m for m in lines), lines
    assert {r["learner"]: r["env_steps_max"] for r in csv.DictReader(open(out["csv"]))} == {"sarsa": "450", "td3": "600"}
    # A seed the file does not list, run on its own, joins the table; the next table without --seeds keeps it.
    lines.clear()
    out, failed = compare(str(path), ["run.total_steps=150"], jobs=1, seeds=[7], log=lines.append, learners=["td3"])
    assert not failed and [m for m in lines if m.startswith("start")] == ["start td3__seed7 (new)"]
    out = write_report(load_experiment(str(path), ["run.total_steps=150"]))
    assert {r["learner"]: r["seeds"] for r in csv.DictReader(open(out["csv"]))} == {"sarsa": "2", "td3": "3"}


def _write(path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, list(dict.fromkeys(k for r in rows for k in r)))
        w.writeheader()
        w.writerows(rows)


def test_the_table_gives_success_episode_length_and_losses(tmp_path):
    """Report 002's columns, from hand-written run logs: means over seeds of the last evaluation's success
    rate and length, and of each loss's last logged value (blank before updates start)."""
    exp = load_experiment(str(_experiment(tmp_path)), ["run.total_steps=200"])
    for job in exp.jobs:
        s = job.seed
        _write(job.run_dir / "eval.csv", [
            {"step": 100, "return_mean": -50.0, "return_std": 1.0, "length_mean": 90.0, "time": 1.0,
             "success_rate": 0.0},
            {"step": 200, "return_mean": -10.0 - 10 * s, "return_std": 1.0, "length_mean": 20.0 + 10 * s,
             "time": 2.0, "success_rate": 0.5 + 0.5 * s, "carracing_score": 600.0 + 100 * s}])
        _write(job.run_dir / "train.csv", [
            {"step": 100, "episode_return": -60.0, "episode_length": 100.0, "time": 1.0, "loss_q": ""},
            {"step": 200, "episode_return": -20.0, "episode_length": 30.0, "time": 2.0, "loss_q": 0.2 + 0.2 * s}])
    out = write_report(exp)
    rows = {r["learner"]: r for r in csv.DictReader(open(out["csv"]))}
    for r in rows.values():
        assert float(r["final_return_mean"]) == -15.0 and float(r["final_success_rate"]) == 0.75
        assert float(r["final_length_mean"]) == 25.0 and abs(float(r["final_loss_q"]) - 0.3) < 1e-12
        assert float(r["final_carracing_score"]) == 650.0
        # The mean of each seed's last (up to 5) evaluations: -30 and -35.
        assert float(r["recent_return_mean"]) == -32.5 and float(r["recent_return_std"]) == 2.5
    md = out["md"].read_text()
    assert "success (final eval)" in md and "episode length (final eval)" in md
    # Beside mean ± std, the IQM and the mean with their intervals: 2 runs, so each interval is their range.
    assert ("| -15.0 ± 5.0 | -15.0 [-20.0, -10.0] | -15.0 [-20.0, -10.0] | -32.5 ± 2.5 | 75 % | 25.0 | 650.0 |"
            in md and "loss_q 0.3" in md)
    assert "CarRacing-v3 score (final eval" in md
    assert out["training_png"].read_bytes()[:4] == b"\x89PNG"


def test_the_table_gives_intervals_over_seeds(tmp_path):
    """IQM and mean with bootstrap intervals, P(one learner beats another) and the performance profile, from
    hand-written logs of 5 seeds whose figures a person can recompute."""
    exp = load_experiment(str(_experiment(tmp_path, seeds=[0, 1, 2, 3, 4])), ["run.total_steps=200"])
    finals = {"sarsa": [1.0, 2.0, 3.0, 4.0, 100.0], "td3": [-1.0, -2.0, 0.0, 0.0, 2.5]}
    for job in exp.jobs:
        _write(job.run_dir / "eval.csv", [{"step": 100, "return_mean": -50.0, "time": 1.0},
                                          {"step": 200, "return_mean": finals[job.learner][job.seed], "time": 2.0}])
    out = write_report(exp)
    rows = {r["learner"]: r for r in csv.DictReader(open(out["csv"]))}
    # 5 runs: floor(5/4) = 1 dropped at each end, so the IQM is the mean of the middle three.
    assert float(rows["sarsa"]["final_return_iqm"]) == 3.0 and float(rows["td3"]["final_return_iqm"]) == -1 / 3
    assert float(rows["sarsa"]["final_return_mean"]) == 22.0
    # The mean's interval lies within the runs' range and holds the mean; the outlier makes it wide above.
    lo, hi = float(rows["sarsa"]["final_return_mean_ci_low"]), float(rows["sarsa"]["final_return_mean_ci_high"])
    assert 1.0 <= lo < 22.0 < hi <= 100.0 and hi - 22.0 > 22.0 - lo
    md = out["md"].read_text()
    assert "## Over seeds: intervals and probability of improvement" in md
    assert "| sarsa | 5 | 22.0 ± 39.0 | 3.0 [" in md and "1.0, 2.0, 3.0, 4.0, 100.0 |" in md
    # sarsa's 25 pairs with td3: it loses only 2.5 > 1 and 2.5 > 2, so P = 23/25.
    pairs = {(r["x"], r["y"]): r for r in csv.DictReader(open(out["pairs_csv"]))}
    assert float(pairs[("sarsa", "td3")]["p_x_beats_y"]) == pytest.approx(23 / 25)
    assert float(pairs[("td3", "sarsa")]["p_x_beats_y"]) == pytest.approx(2 / 25)
    assert float(pairs[("sarsa", "td3")]["ci_low"]) <= 23 / 25 <= float(pairs[("sarsa", "td3")]["ci_high"])
    assert "| sarsa | — | 0.92 [" in md and "| td3 | 0.08 [" in md
    assert out["profile_png"].read_bytes()[:4] == b"\x89PNG" and out["profile_png"].stat().st_size > 10_000
    # softac report shows the comparison's own intervals and profile once, with the profile's caption.
    from softac.report import make_report

    page = make_report(exp.out_dir)["md"].read_text()
    assert page.count("Over seeds: intervals and probability of improvement") == 1
    assert page.count("](comparison_profile.png)") == 1 and "*Performance profile: the fraction" in page


def _processes_naming(text: str) -> list[int]:
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and text in (proc / "cmdline").read_bytes().decode(errors="replace"):
                pids.append(int(proc.name))
        except OSError:
            pass  # the process ended while we looked
    return pids


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="reads the process table from /proc")
def test_a_stopped_comparison_stops_its_runs(tmp_path):
    """SIGTERM to `softac compare` ends its training processes too; each keeps its last checkpoint."""
    path, runs = _experiment(tmp_path), str(tmp_path / "out")
    cmd = [sys.executable, "-u", "-m", "softac.cli", "compare", str(path), "run.total_steps=1000000", "--jobs", "2"]
    parent = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        while len(_processes_naming(runs)) < 2 and time.monotonic() < deadline and parent.poll() is None:
            time.sleep(0.2)
        assert len(_processes_naming(runs)) == 2, "the runs did not start"
        time.sleep(2)  # let them get past their imports
        parent.send_signal(signal.SIGTERM)
        out, _ = parent.communicate(timeout=60)
        assert parent.returncode == 1 and "interrupted; every run keeps its last checkpoint" in out
        deadline = time.monotonic() + 10  # terminated children may take a moment to go
        while _processes_naming(runs) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _processes_naming(runs), "training processes outlived the comparison"
    finally:  # whatever failed, leave nothing running
        if parent.poll() is None:
            parent.kill()
        for pid in _processes_naming(runs):
            os.kill(pid, signal.SIGKILL)


def test_bad_experiments_are_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(ConfigError, match="unknown key 'seed'; valid keys"):
        load_experiment(str(_experiment(tmp_path, seed=[0])))
    bad = _experiment(tmp_path, learners={"x": {"preset": "no-such-preset"}})
    with pytest.raises(ConfigError, match="compare.learners.x: unknown preset or file 'no-such-preset'"):
        load_experiment(str(bad))
    with pytest.raises(ConfigError, match="not an experiment"):
        load_experiment("experiments/pendulum.yaml")
    assert cli.main(["compare", str(_experiment(tmp_path, seeds="zero"))]) == 2
    err = capsys.readouterr().err.strip()
    assert "compare.seeds must be a non-empty list of integers" in err and "\n" not in err
    assert cli.main(["compare", str(_experiment(tmp_path)), "--learners", "sac"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no learner 'sac'; the learners are sarsa, td3" in err and "\n" not in err
    for args, message in ((["--jobs", "0"], "--jobs: runs at a time, an integer >= 1"),
                          (["--jobs", "-2"], "--jobs: runs at a time, an integer >= 1"),
                          (["--seeds", "0", "0"], "seeds must differ, got [0, 0]")):
        assert cli.main(["compare", str(_experiment(tmp_path)), *args]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err
    assert not (tmp_path / "out").exists()  # nothing started


def test_settings_cross_every_learner_and_seed(tmp_path):
    """compare.settings: each learner x each setting x each seed, labelled learner__setting, the setting's
    overrides applied after the learner's."""
    path = _experiment(tmp_path, settings={"lr-small": {"algo.lr_actor": 1e-4}, "lr-big": ["algo.lr_actor=1e-2"]},
                       learners={"td3": {"preset": "pendulum-td3", "overrides": {"algo.lr_actor": 5e-4}}})
    exp = load_experiment(str(path))
    assert sorted(exp.labels) == ["td3__lr-big", "td3__lr-small"]  # (the file is written with sorted keys)
    assert sorted((j.label, j.seed, j.cfg.algo.lr_actor) for j in exp.jobs) == [
        ("td3__lr-big", 0, 1e-2), ("td3__lr-big", 1, 1e-2), ("td3__lr-small", 0, 1e-4), ("td3__lr-small", 1, 1e-4)]
    assert {j.run_dir for j in exp.jobs} == {tmp_path / "out" / l / f"seed{s}" for l in exp.labels for s in (0, 1)}


def test_the_report001_grid_builds():
    exp = load_experiment("experiments/report001-bipedal.yaml")
    assert exp.labels == ["ddpg", "td3", "sac-fixed-min", "sac-fixed-mean", "sac-fixed-median", "sac-learned"]
    assert len(exp.jobs) == 18 and {j.cfg.run.total_steps for j in exp.jobs} == {300_000}
    by = {j.label: j.cfg.algo for j in exp.jobs if j.seed == 0}
    assert (by["ddpg"].n_critics, by["ddpg"].policy_delay, by["ddpg"].target_noise) == (1, 1, 0.0)
    assert (by["td3"].n_critics, by["td3"].policy_delay, by["td3"].target_noise) == (2, 2, 0.2)
    assert [by[f"sac-fixed-{a}"].aggregation for a in ("min", "mean", "median")] == ["min", "mean", "median"]
    # The median of 2 critics is their mean: the median learner has 3, the smallest N where it differs.
    assert [by[f"sac-fixed-{a}"].n_critics for a in ("min", "mean", "median")] == [2, 2, 3]
    assert not by["sac-fixed-min"].learn_alpha and by["sac-learned"].learn_alpha
    assert {(a.hidden_sizes, a.batch_size, a.lr_actor, a.lr_critic, a.tau) for a in by.values()} == {
        ((512, 512), 64, 1e-3, 2e-3, 0.005)}


def test_report004_experiment2_runs_the_lstm_beside_the_mlps_on_seed_42(tmp_path):
    exp = load_experiment("report004-hardcore-lstm", ["run.total_steps=30000"], out_dir=str(tmp_path))
    assert exp.labels == ["sac-v1", "sac-v2", "sac-v2-lstm"] and exp.seeds == [42]
    by = {j.label: j.cfg for j in exp.jobs}
    assert [by[n].algo.memory for n in exp.labels] == ["none", "none", "lstm"]
    assert {c.env.id for c in by.values()} == {"BipedalWalkerHardcore-v3"}
    assert {c.run.seed for c in by.values()} == {42} and {c.run.total_steps for c in by.values()} == {30_000}
    assert not by["sac-v1"].algo.learn_alpha and by["sac-v2"].algo.learn_alpha
    # The table names a packaged experiment as it is typed, not by this installation's path to it.
    assert "`softac compare report004-hardcore-lstm run.total_steps=30000`" in _markdown(exp, [])


def test_a_run_alone_may_take_more_threads():
    """Runs share the cores, so each has one thread unless the file or the command line gives it more (report
    000's asymmetric run to 500k frames: `run.total_steps=250000 run.threads=2`)."""
    spec = "experiments/report000-racing.yaml"
    assert {j.cfg.run.threads for j in load_experiment(spec, [], None, [0]).jobs} == {1}
    assert {j.cfg.run.threads for j in load_experiment(spec, ["run.threads=2"], None, [0]).jobs} == {2}


def test_a_run_stopped_by_a_signal_is_reported_as_stopped_not_failed(tmp_path):
    """`softac train` exits 128 + signum when SIGTERM stops it at a checkpoint: compare says the run stopped and
    resumes, and keeps "failed" for runs that crashed."""
    from softac.compare import run_jobs

    class Exited:  # a process that has already ended with ``code``
        def __init__(self, code):
            self.returncode = code

        def poll(self):
            return self.returncode

    exp = load_experiment(str(_experiment(tmp_path)), ["run.total_steps=300"])
    codes = {"sarsa": 128 + signal.SIGTERM, "td3": 1}
    lines = []
    failed = run_jobs(exp, 2, lines.append, learners=None, launch=lambda job, cmd, out, env: Exited(codes[job.label]))
    assert len(failed) == 4
    assert sum("stopped sarsa__seed" in m and "by SIGTERM" in m and "resumes it" in m for m in lines) == 2
    assert sum("FAILED td3__seed" in m for m in lines) == 2
