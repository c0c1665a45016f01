"""Testing a run's policy on other env settings than it trained on: `softac eval RUN env.*=...`, and a comparison's
`tests:` section (report 003's 100-episode tests: success rate, mean return, mean return of the successful
episodes), with its per-episode results and figures."""

import csv
import re

import pytest
import yaml

from softac import cli, load
from softac.agent import evaluate_policy
from softac.compare import load_experiment, write_report
from softac.config import ConfigError
from test_best import _write

# A run that makes no update (learning_starts beyond its steps): its policy is the initial actor, which is all a
# test of the testing needs, on 40-step BipedalWalker episodes of one fixed terrain.
TINY = {"env.id": "BipedalWalker-v3", "env.max_episode_steps": 40, "env.bipedal.terrain": "fixed",
        "env.bipedal.terrain_seed": 2, "env.bipedal.refined_reward": True, "run.total_steps": 120,
        "run.eval_every": 120, "run.eval_episodes": 2, "run.checkpoint_every": 120, "run.log_every": 40,
        "algo.learning_starts": 1000, "algo.hidden_sizes": [8, 8], "buffer.capacity": 1000}
TESTS = {"random-terrain": {"env.bipedal.terrain": "random", "episodes": 3}, "training-terrain": {}}


def _experiment(tmp_path, tests=TESTS, seeds=(0,)):
    spec = {"seeds": list(seeds), "out_dir": str(tmp_path / "out"), "overrides": TINY,
            "learners": {"fixed": {"preset": "pendulum-td3"}}, "tests": tests}
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump({"description": "tiny report 003", "compare": spec}))
    return path


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report003")
    path = _experiment(tmp)
    # The run trained here, in this process (a compare's own process would import torch again): compare then finds
    # it finished, skips it and tests it.
    (job,) = load_experiment(str(path)).jobs
    config = tmp / "run.yaml"
    config.write_text(yaml.safe_dump(cli.C.to_dict(job.cfg)))
    assert cli.main(["train", str(config), "--run-dir", str(job.run_dir)]) == 0
    assert cli.main(["compare", str(path), "--jobs", "1"]) == 0
    return path, tmp / "out"


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_a_compare_tests_section_writes_columns_episodes_and_figures(compared, capsys):
    path, out = compared
    run = out / "fixed" / "seed0"
    random_eps, own_eps = _rows(run / "tests" / "random-terrain.csv"), _rows(run / "tests" / "training-terrain.csv")
    # The test's own episode count, else run.eval_episodes; seeds from 10,000,000 (softac eval's range).
    assert [r["seed"] for r in random_eps] == ["10000000", "10000001", "10000002"] and len(own_eps) == 2
    # One fixed terrain and the deterministic policy replay one episode; random terrain gives new ones.
    assert own_eps[0]["return"] == own_eps[1]["return"]
    assert len({r["return"] for r in random_eps}) == 3
    assert {r["is_success"] for r in random_eps + own_eps} == {"0.0"}
    row = _rows(out / "comparison.csv")[0]
    mean = sum(float(r["return"]) for r in random_eps) / 3
    assert abs(float(row["test_random-terrain_return_mean"]) - mean) < 1e-9
    assert float(row["test_random-terrain_success_rate"]) == 0.0 and row["test_training-terrain_episodes"] == "2"
    md = (out / "comparison.md").read_text()
    assert "random-terrain: success | random-terrain: mean return (± std over seeds) | random-terrain: mean return " \
           "of the successful episodes | training-terrain: success" in md
    assert f"| 0 % | {mean:.1f} ± 0.0 | — |" in md and "replays one episode" in md
    for name in ("comparison_tests.png", "comparison_training_return.png", "comparison.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    record = yaml.safe_load((run / "tests" / "random-terrain.yaml").read_text())
    assert record["step"] == 120 and record["env"]["bipedal"]["terrain"] == "random"
    # Nothing moved on: the same command tests nothing again.
    capsys.readouterr()
    assert cli.main(["compare", str(path), "--jobs", "1"]) == 0
    assert "test random-terrain" not in capsys.readouterr().out


def _eval(run, *args, capsys) -> tuple[int, str, str]:
    code = cli.main(["eval", str(run), "--episodes", "2", *args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_eval_takes_env_overrides_and_refuses_others_in_one_line(compared, capsys):
    run = compared[1] / "fixed" / "seed0"
    code, out, _ = _eval(run, capsys=capsys)
    assert code == 0 and "± 0.0" in out and "replay one" in out  # its own fixed terrain: one episode twice
    code, out, _ = _eval(run, "env.bipedal.terrain=random", capsys=capsys)
    lo, hi = map(float, re.search(r"min (-?[\d.]+), max (-?[\d.]+)", out).groups())
    assert code == 0 and "with env.bipedal.terrain=random" in out and lo < hi  # two new terrains
    # The Python API's evaluation takes the same overrides.
    agent = load(run)
    own, _ = evaluate_policy(agent, n_episodes=2, return_episode_rewards=True)
    new, _ = evaluate_policy(agent, n_episodes=2, return_episode_rewards=True,
                             env_overrides={"env.bipedal.terrain": "random"})
    assert own[0] == own[1] and new[0] != new[1]
    for bad, said in (("algo.gamma=0.5", "env.* settings"), ("env.pomdp.mask=velocities", "observation becomes"),
                      ("env.bipedal.terrain=rnd", "'random', 'fixed'")):
        code, out, err = _eval(run, bad, capsys=capsys)
        assert code == 2 and not out and err.count("\n") == 1 and said in err, err
        if said != "'random', 'fixed'":  # what may be overridden is named
            assert "env.bipedal.terrain, env.bipedal.terrain_seed" in err


def test_the_test_columns_pool_episodes_over_seeds(tmp_path):
    """From hand-written results: seed 0 succeeds in 2 of 3 episodes (returns 300, 310, -50), seed 1 in 1 of 2
    (290, -20): success 3/5 = 60 %, successful episodes' mean 300, mean return (186.67 and 135) 160.83 ± 25.83."""
    exp = load_experiment(str(_experiment(tmp_path, seeds=(0, 1))))
    results = {0: [(300.0, 1.0), (310.0, 1.0), (-50.0, 0.0)], 1: [(290.0, 1.0), (-20.0, 0.0)]}
    for job in exp.jobs:
        _write(job.run_dir / "eval.csv", [{"step": 120, "return_mean": 1.0, "return_std": 0.0, "length_mean": 40,
                                           "time": 1.0}])
        for name in ("random-terrain", "training-terrain"):
            _write(job.run_dir / "tests" / f"{name}.csv",
                   [{"episode": i, "seed": 10_000_000 + i, "return": r, "length": 40, "is_success": s}
                    for i, (r, s) in enumerate(results[job.seed])])
            test = {"overrides": {"env.bipedal.terrain": "random"} if name == "random-terrain" else {},
                    "episodes": 3 if name == "random-terrain" else 2, "seed": 10_000_000, "stochastic": False}
            (job.run_dir / "tests" / f"{name}.yaml").write_text(yaml.safe_dump({"test": test, "step": 120}))
    out = write_report(exp)
    row = _rows(out["csv"])[0]
    assert float(row["test_random-terrain_success_rate"]) == 0.6
    assert float(row["test_random-terrain_success_return_mean"]) == 300.0
    assert abs(float(row["test_random-terrain_return_mean"]) - 160.8333333) < 1e-6
    assert abs(float(row["test_random-terrain_return_std"]) - 25.8333333) < 1e-6
    assert "| 60 % | 160.8 ± 25.8 | 300.0 |" in out["md"].read_text()
    assert out["tests_png"].read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("tests, said", [
    ({"t": {"algo.gamma": 0.5}}, "neither an option"),
    ({"t": {"episodes": 0}}, "episodes: a whole number >= 1"),
    ({"a/b": {}}, "test name 'a/b'"),
    ({"t": {"env.pomdp.mask": "velocities"}}, "observation becomes"),
])
def test_a_bad_tests_section_is_refused_before_any_run(tmp_path, tests, said):
    path = _experiment(tmp_path, tests=tests)
    with pytest.raises(ConfigError, match=re.escape(said)) as e:
        load_experiment(str(path))
    assert "\n" not in str(e.value) and "compare.tests" in str(e.value)
    assert not (tmp_path / "out").exists()
