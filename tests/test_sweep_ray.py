"""softac sweep --ray and softac compare --ray on a local Ray of 2 CPUs, started and shut down here."""

import csv

import pytest
import yaml

ray = pytest.importorskip("ray", reason="the Ray path needs Ray Tune (pip install 'softac[ray]')")
optuna = pytest.importorskip("optuna", reason="softac sweep needs Optuna (pip install 'softac[sweep]')")

from softac.compare import compare  # noqa: E402
from softac.sweep import sweep  # noqa: E402

TINY = {"algo": {"hidden_sizes": [16, 16], "batch_size": 16, "learning_starts": 100, "compile": "off"},
        "buffer": {"capacity": 2000},
        "run": {"total_steps": 300, "eval_every": 100, "eval_episodes": 1, "checkpoint_every": 100, "log_every": 100}}


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def test_sweep_on_ray_lands_in_the_same_table(tmp_path, local_ray):
    spec = {"space": {"algo.lr_actor": {"loguniform": [1e-4, 1e-2]}, "algo.batch_size": {"choice": [8, 16]}},
            "seeds": [0], "n_trials": 2, "sampler": "random", "pruner": "successive-halving",
            "out_dir": str(tmp_path / "sweep")}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump({"extends": "pendulum", **TINY, "sweep": spec}, sort_keys=False))
    lines = []
    out = sweep(str(path), ray="local", log=lines.append)
    study = optuna.load_study(study_name="tiny", storage=f"sqlite:///{tmp_path / 'sweep' / 'sweep.db'}")
    assert len(study.trials) == 2 and all(t.user_attrs["ray"] for t in study.trials), lines
    rows = list(csv.DictReader(open(out["csv"])))
    assert len(rows) == 2 and all(r["status"] in ("complete", "pruned") for r in rows)
    assert any(r["status"] == "complete" for r in rows) and (tmp_path / "sweep" / "best.yaml").exists()
    for t in study.trials:
        run = tmp_path / "sweep" / "trials" / f"{t.number:03d}" / "seed0"
        config = yaml.safe_load((run / "config.yaml").read_text())
        # One CPU per trial: one torch thread; the trial trained the settings Optuna proposed.
        assert config["run"]["threads"] == 1 and config["algo"]["batch_size"] == t.params["algo.batch_size"]
        assert (run / "checkpoint.pt").exists()
        if t.state.name == "COMPLETE":
            evals = list(csv.DictReader(open(run / "eval.csv")))
            assert len(evals) == 3 and t.value == pytest.approx(sum(float(e["return_mean"]) for e in evals) / 3)


def test_compare_on_ray_runs_every_learner_and_seed(tmp_path, local_ray):
    exp = tmp_path / "exp.yaml"
    small = {"algo.hidden_sizes": [16, 16], "algo.batch_size": 16, "algo.learning_starts": 100, "algo.compile": "off"}
    exp.write_text(yaml.safe_dump({"compare": {
        "seeds": [0, 1], "out_dir": str(tmp_path / "cmp"),
        "overrides": {"run.total_steps": 200, "run.eval_every": 100, "run.eval_episodes": 1},
        "learners": {"sac": {"preset": "pendulum", "overrides": small}}}}))
    lines = []
    out, failed = compare(str(exp), ray="local", log=lines.append)
    assert not failed, lines
    assert "2 at a time" in lines[0]  # the cluster's CPUs
    (row,) = list(csv.DictReader(open(out["csv"])))
    assert row["seeds"] == "2" and row["env_steps"] == "200"
