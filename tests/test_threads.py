"""run.threads: auto, the rule that resolves it, and the OpenMP wait policy (softac.threads)."""

import importlib
import math

import pytest
import torch
import yaml

from softac import threads as T
from softac.config import ConfigError, from_dict, load_config


@pytest.fixture
def set_threads(monkeypatch):
    """The thread counts runs give torch, recorded instead of set: the tests' runs stay on one thread (more
    threads on a machine whose cores are busy would take many times as long)."""
    calls = []
    monkeypatch.setattr(torch, "set_num_threads", calls.append)
    return calls


def test_the_rule_gives_no_more_threads_than_the_update_can_use_nor_than_cores_are_idle():
    K = T.MACS_PER_EXTRA_THREAD
    # Pendulum's and BipedalWalker's SAC updates (~5e7, ~1e8 MACs): one thread, however idle the machine.
    assert T.choose_threads(2, 0.0, 5.2e7) == 1
    assert T.choose_threads(16, 0.0, 1e8) == 1
    # An update over images: every idle core; one busy process takes one, two take both.
    assert T.choose_threads(2, 0.1, math.inf) == 2
    assert T.choose_threads(2, 1.0, math.inf) == 1
    assert T.choose_threads(2, 2.0, math.inf) == 1
    assert T.choose_threads(16, 3.2, math.inf) == 13
    # A large MLP update: one more thread per K multiply-adds, within the idle cores.
    assert T.choose_threads(16, 0.0, 2.5 * K) == 3
    assert T.choose_threads(16, 14.0, 2.5 * K) == 2
    assert T.choose_threads(2, 0.4, 2.5 * K) == 2  # 1.6 idle cores round to 2
    assert T.choose_threads(2, 0.6, 2.5 * K) == 1
    # Never below one, on one core or beside more busy processes than cores.
    assert T.choose_threads(1, 0.0, math.inf) == 1
    assert T.choose_threads(4, 9.0, math.inf) == 1


def test_busy_jiffies_are_read_for_the_processes_cpus_only(tmp_path):
    stat = tmp_path / "stat"
    # user nice system idle iowait irq softirq steal guest guest_nice
    stat.write_text("cpu  30 10 10 900 50 0 0 0 0 0\n"
                    "cpu0 20 0 5 400 25 0 0 0 0 0\n"
                    "cpu1 10 10 5 500 25 0 0 0 0 0\n"
                    "intr 12345\n")
    assert T.cpu_jiffies([1], str(stat)) == (25, 550)  # niced time is busy; idle and iowait are not
    assert T.cpu_jiffies([0, 1], str(stat)) == (50, 1000)
    with pytest.raises(OSError):
        T.cpu_jiffies([7], str(stat))


def test_the_update_size_is_batch_times_trained_parameters():
    from gymnasium.spaces import Box, Dict

    class Learner:
        def __init__(self):
            self.actor = torch.nn.Linear(3, 4)  # 16 parameters
            self.critic = torch.nn.Sequential(torch.nn.Linear(4, 2), self.actor)  # 10 more; the actor's counted once
            self.critic_target = torch.nn.Linear(4, 2).requires_grad_(False)  # not trained: not counted

    cfg = load_config("pendulum", ["algo.batch_size=8"]).algo
    assert T.update_macs(Learner(), cfg, Dict({"obs": Box(-1, 1, (3,))})) == 8 * 26
    assert T.update_macs(Learner(), cfg, Dict({"image": Box(0, 255, (3, 64, 64))})) == math.inf


def test_auto_is_the_default_and_configs_from_before_it_still_load():
    assert load_config("pendulum").run.threads == "auto"
    old = from_dict({"run": {"threads": 0}})  # what runs saved before auto say: torch's default
    assert old.run.threads == 0 and T.resolve_threads(old.run.threads, math.inf) is None
    assert from_dict({"run": {"threads": 2}}).run.threads == 2
    assert T.resolve_threads(3, math.inf).threads == 3
    with pytest.raises(ConfigError, match="run.threads: expected int or one of 'auto', got 'many'"):
        load_config("pendulum", ["run.threads=many"])


def _fake_machine(monkeypatch, cores: int, busy: float):
    monkeypatch.setattr(T, "usable_cores", lambda: cores)
    monkeypatch.setattr(T, "busy_cores", lambda: (busy, "test"))
    monkeypatch.setattr(importlib.import_module("softac.train.loop"), "update_macs", lambda *a: math.inf)


def test_auto_resolves_to_a_number_in_the_runs_config_and_a_resume_keeps_it(tiny_cfg, tmp_path, monkeypatch,
                                                                               capsys, set_threads):
    from softac.train import train

    _fake_machine(monkeypatch, cores=4, busy=1.0)
    run = tmp_path / "run"
    train(tiny_cfg("run.total_steps=250", "run.checkpoint_every=250"), run_dir=run)
    assert yaml.safe_load((run / "config.yaml").read_text())["run"]["threads"] == 3
    assert "torch threads: 3 (auto: 4 cores, 1.0 busy (test), images)" in capsys.readouterr().out
    assert set_threads == [3]
    # Resumed with auto on a machine now busier: the run goes on on the threads it started with.
    _fake_machine(monkeypatch, cores=4, busy=3.0)
    train(tiny_cfg("run.total_steps=300", "run.checkpoint_every=250"), resume=True, run_dir=run)
    assert yaml.safe_load((run / "config.yaml").read_text())["run"]["threads"] == 3
    assert set_threads == [3, 3]


def test_an_explicit_thread_count_is_kept(tiny_cfg, tmp_path, monkeypatch, capsys, set_threads):
    from softac.train import train

    _fake_machine(monkeypatch, cores=4, busy=0.0)  # where auto would take 4
    train(tiny_cfg("run.total_steps=250", "run.threads=2"), run_dir=tmp_path / "run")
    assert yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())["run"]["threads"] == 2
    assert set_threads == [2]
    assert "torch threads" not in capsys.readouterr().out


def test_a_small_update_gets_one_thread_without_sampling_the_load(monkeypatch):
    monkeypatch.setattr(T, "usable_cores", lambda: 8)
    monkeypatch.setattr(T, "busy_cores", lambda: pytest.fail("the load was sampled"))
    choice = T.resolve_threads("auto", 5.2e7)
    assert choice.threads == 1 and "too small for a second thread" in choice.reason


def test_waiting_openmp_threads_spin_briefly_unless_the_user_said_otherwise(monkeypatch):
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    monkeypatch.delenv("GOMP_SPINCOUNT", raising=False)
    T.bounded_openmp_waits()
    assert T.os.environ["GOMP_SPINCOUNT"] == str(T.SPIN_COUNT) and "OMP_WAIT_POLICY" not in T.os.environ
    assert 0 < T.SPIN_COUNT < 300_000  # shorter than libgomp's own spin
    monkeypatch.delenv("GOMP_SPINCOUNT")
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")  # the user's policy: left alone
    T.bounded_openmp_waits()
    assert T.os.environ["OMP_WAIT_POLICY"] == "PASSIVE" and "GOMP_SPINCOUNT" not in T.os.environ
    monkeypatch.delenv("OMP_WAIT_POLICY")
    monkeypatch.setenv("GOMP_SPINCOUNT", "500")  # the user's spin count: left alone
    T.bounded_openmp_waits()
    assert T.os.environ["GOMP_SPINCOUNT"] == "500" and "OMP_WAIT_POLICY" not in T.os.environ


def test_a_sweeps_parallel_workers_share_the_cores_and_a_number_is_kept(monkeypatch):
    from types import SimpleNamespace

    from softac.sweep import trial_threads

    monkeypatch.setattr(T, "usable_cores", lambda: 4)
    sweep = lambda threads: SimpleNamespace(base_cfg=from_dict({"run": {"threads": threads}}))
    assert trial_threads(sweep("auto"), 1) is None  # one process: each trial's run resolves auto itself
    assert trial_threads(sweep("auto"), 2) == 2  # workers that start together would find each other's cores idle
    assert trial_threads(sweep(0), 3) == 1
    assert trial_threads(sweep(3), 2) == 3
