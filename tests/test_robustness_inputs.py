"""Every bad input is one line naming it and what is valid, with nothing created; nothing non-finite passes.

Each case runs the command as a user would (``softac.cli.main``): exit status 2 and one error line, and no run
directory or output file left behind. Options refused by argparse print its usage first, then the one error line.
"""

import contextlib
import csv
import ctypes
import os
import shutil
import sys
import unittest.mock

import gymnasium as gym
import numpy as np
import pytest
import torch

import softac
from softac.cli import main
from softac.config import ConfigError, load_config
from softac.train.checkpoint import load_checkpoint, save_checkpoint

TINY = ["algo.hidden_sizes=[16,16]", "algo.batch_size=16", "algo.learning_starts=100", "run.total_steps=200",
        "run.eval_every=100000", "run.eval_episodes=1", "run.checkpoint_every=200", "run.progress=false",
        "buffer.capacity=1000"]


def refused(capsys, *argv) -> str:
    """Run ``softac ARGV``; assert it exits 2 with one error line (after argparse's usage, if argparse refused it)
    and return that line."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:  # argparse: usage, then `softac CMD: error: argument --x: ...`
        code, by_argparse = e.code, True
    else:
        by_argparse = False
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2, lines
    errors = [line for line in lines if "error:" in line]
    assert len(errors) == 1 and lines[-1] == errors[0], lines
    assert by_argparse or len(lines) == 1, lines
    return errors[0]


def poisoned(run, into, fill) -> None:
    """A copy of ``run`` whose actor's float tensors are replaced by ``fill(tensor)``, saved as softac saves."""
    shutil.copytree(run, into)
    state = load_checkpoint(into)
    for t in state["algo"]["actor"].values():
        if t.is_floating_point():
            t.copy_(fill(t))
    save_checkpoint({k: v for k, v in state.items() if k != "format"}, into / "checkpoint.pt")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One small trained Pendulum run, a copy with NaN in its actor, and a copy with finite weights so large
    (+-3e38, alternating) that the actor's sums overflow to inf - inf = NaN."""
    root = tmp_path_factory.mktemp("runs")
    assert main(["train", "pendulum", *TINY, "--run-dir", str(root / "good")]) == 0
    poisoned(root / "good", root / "nan", lambda t: torch.full_like(t, float("nan")))
    alternating = lambda t: (3e38 * (1 - 2 * (torch.arange(t.numel()) % 2))).reshape(t.shape).to(t.dtype)
    poisoned(root / "good", root / "overflow", alternating)
    return root


# --------------------------------------------------------------------------- settings
@pytest.mark.parametrize("overrides, message", [
    (["algo.lr_actor=inf"], "algo.lr_actor: inf is not a finite number; valid: (0.0, inf)"),
    (["algo.tau=nan"], "algo.tau: nan is not a finite number; valid: (0.0, 1.0]"),
    (["algo.gamma=nan"], "algo.gamma: nan is not a finite number; valid: [0.0, 1.0]"),
    (["algo.lr_critic=1e999"], "algo.lr_critic: inf is not a finite number"),
    (["algo.target_entropy=-inf"], "algo.target_entropy: -inf is not a finite number; valid: a finite number"),
    (["algo=td3", "algo.target_noise_clip=inf"], "algo.target_noise_clip: inf is not a finite number"),
    (["env.parking.reward_weights=[1, .inf, 0, 0, 0.02, 0.02]"], "env.parking.reward_weights[1]: inf is not a finite"),
    (["algo.log_std_min=5", "algo.log_std_max=-5"],
     "algo.log_std_min = 5.0 is not below algo.log_std_max = -5.0; valid: min < max"),
    (["algo.log_std_min=3"], "algo.log_std_min = 3.0 is not below algo.log_std_max = 2.0"),  # the default max
    (["algo.hidden_sizes=[0]"], "algo.hidden_sizes[0]: 0 is out of range; valid: [1, 1000000]"),
    (["algo.hidden_sizes=[64, -1]"], "algo.hidden_sizes[1]: -1 is out of range; valid: [1, 1000000]"),
    (["algo.cnn_channels=[32, 64]"], "algo.cnn_channels: [32, 64] is not valid; expected 3 widths"),
    (["run.seed=-1"], "run.seed: -1 is out of range; valid: [0, inf)"),
    # Pendulum's replay: s and s' of 3 float32, a of 1, r and terminated: 36 bytes x 1e12 = 33,527.6 GiB.
    (["buffer.capacity=1e12"], "buffer.capacity: 1,000,000,000,000 transitions need 33,527.6 GiB of replay memory"),
    # Numbers too large for any machine, and work that would never end: each key's range, as `softac keys` says.
    (["algo.batch_size=1e40"], "algo.batch_size: 10000000000000000303786028427003666890752 is out of range; "
                               "valid: [1, 100000000]"),
    (["algo.n_critics=1e30"], "algo.n_critics: 1000000000000000019884624838656 is out of range; valid: [1, 100]"),
    (["algo.hidden_sizes=[1e30]"], "algo.hidden_sizes[0]: 1000000000000000019884624838656 is out of range"),
    (["algo.hidden_sizes=[1e8]"], "algo.hidden_sizes[0]: 100000000 is out of range; valid: [1, 1000000]"),
    (["algo.batch_size=1e11"], "algo.batch_size: 100000000000 is out of range"),
    (["env.n_envs=100000"], "env.n_envs: 100000 is out of range; valid: [1, 1024]"),
    (["run.threads=1e30"], "run.threads: 1000000000000000019884624838656 is out of range; valid: [0, 4096]"),
    (["env.max_episode_steps=1e30"], "env.max_episode_steps: 1000000000000000019884624838656 is out of range"),
    (["buffer.her_k=1e30"], "buffer.her_k: 1000000000000000019884624838656 is out of range; valid: [1, 100]"),
    (["run.eval_episodes=1e9"], "run.eval_episodes: 1000000000 is out of range; valid: [1, 100000]"),
    (["algo.critic_keys=[]"], "algo.critic_keys: [] names no observation leaf for the critics to read"),
    (["algo.actor_keys=[]"], "algo.actor_keys: [] names no observation leaf for the actor to read"),
    (["run.name=../../x"], "run.name='../../x' is not one folder name"),
    (["run.name=."], "run.name='.' is not one folder name"),
], ids=lambda v: v[0] if isinstance(v, list) else None)
def test_bad_setting_is_one_line_and_creates_no_run(overrides, message, tmp_path, capsys):
    err = refused(capsys, "train", "pendulum", *overrides, "run.total_steps=1", "--run-dir", tmp_path / "run")
    assert message in err
    assert not (tmp_path / "run").exists()


def test_endless_run_length_and_a_key_given_twice_are_one_line(tmp_path, capsys):
    err = refused(capsys, "train", "pendulum", "run.total_steps=1e30", "--run-dir", tmp_path / "run")
    assert "run.total_steps: 1000000000000000019884624838656 is out of range; valid: [1, 10000000000]" in err
    assert not (tmp_path / "run").exists()
    # A key typed twice: the last wins, and a line says so.
    from softac import cli

    argv = ["softac", "train", "pendulum", *TINY, "run.seed=1", "run.seed=2", "--run-dir", str(tmp_path / "run")]
    with unittest.mock.patch.object(sys, "argv", argv):
        assert cli._main() == 0
    assert ("note: run.seed is given 2 times on the command line (run.seed=1, run.seed=2); the last, run.seed=2, "
            "is used") in capsys.readouterr().err
    assert load_checkpoint(tmp_path / "run")["config"]["run"]["seed"] == 2


def test_inf_is_a_setting_only_where_its_docstring_says_what_it_means():
    cfg = load_config("pendulum", ["algo=ppo", "algo.clip_obs=inf", "algo.clip_reward=inf"])
    assert cfg.algo.clip_obs == cfg.algo.clip_reward == float("inf")
    with pytest.raises(ConfigError, match=r"algo.clip_obs: nan is not a finite number; valid: \(0.0, inf\]"):
        load_config("pendulum", ["algo=ppo", "algo.clip_obs=nan"])
    assert load_config("pendulum", ["algo.hidden_sizes=[]"]).algo.hidden_sizes == ()  # linear networks


# --------------------------------------------------------------------------- YAML files
@pytest.mark.parametrize("text, message", [
    ("", "the file holds no settings (it is empty or only comments)"),
    ("# a config, someday\n\n", "the file holds no settings (it is empty or only comments)"),
    ("extends: pendulum\nrun:\n  seed: 1\n  seed: 2\n",
     "not valid YAML (line 4): key 'seed' is given twice (first on line 3)"),
    ("extends: pendulum\nrun: {seed: 1}\nrun: {seed: 2}\n",
     "not valid YAML (line 3): key 'run' is given twice (first on line 2)"),
], ids=["empty", "comments", "duplicate", "duplicate-section"])
def test_yaml_file_that_says_nothing_or_says_a_key_twice_is_refused(text, message, tmp_path, capsys):
    path = tmp_path / "exp.yaml"
    path.write_text(text)
    err = refused(capsys, "train", path, "run.total_steps=1", "--run-dir", tmp_path / "run")
    assert f"{path}: {message}" in err
    assert not (tmp_path / "run").exists()


def test_duplicate_keys_are_refused_in_experiment_files_and_overrides_too(tmp_path, capsys):
    path = tmp_path / "exp.yaml"
    path.write_text("compare:\n  seeds: [0]\n  learners:\n    a: {preset: pendulum}\n    a: {preset: pendulum-td3}\n")
    err = refused(capsys, "compare", path)
    assert f"{path}: not valid YAML (line 5): key 'a' is given twice (first on line 4)" in err
    err = refused(capsys, "train", "pendulum", "env.kwargs={g: 1, g: 2}", "run.total_steps=1",
                  "--run-dir", tmp_path / "run")
    assert "override 'env.kwargs={g: 1, g: 2}': key 'g' is given twice" in err
    assert not (tmp_path / "run").exists() and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("command", ["train", "compare"])
def test_yaml_path_that_is_a_directory_is_one_line(command, tmp_path, capsys):
    (tmp_path / "configs.yaml").mkdir()
    err = refused(capsys, command, tmp_path / "configs.yaml", *(["--run-dir", tmp_path / "run"] * (command == "train")))
    assert f"{tmp_path / 'configs.yaml'}: is a directory, not a YAML file" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["configs.yaml"]


# --------------------------------------------------------------------------- command-line arguments
@pytest.mark.parametrize("argv, message", [
    (["eval", "{run}", "--episodes", "0"], "argument --episodes: 0 is out of range; valid: a whole number from 1 "
                                           "to 1,000,000"),
    (["eval", "{run}", "--episodes", "-1"], "argument --episodes: -1 is out of range; valid: a whole number from 1"),
    (["eval", "{run}", "--episodes", "two"], "argument --episodes: expected a whole number from 1 to 1,000,000, "
                                             "got 'two'"),
    (["eval", "{run}", "--episodes", str(10**20)], f"argument --episodes: {10**20} is out of range"),
    (["eval", "{run}", "--seed", "-1"], "argument --seed: -1 is out of range; valid: a whole number >= 0"),
    (["video", "{run}", "--fps", "0"], "argument --fps: 0 is out of range; valid: a whole number >= 1"),
    (["video", "{run}", "--episodes", "0"], "argument --episodes: 0 is out of range"),
    (["video", "{run}", "--seed", "-3"], "argument --seed: -3 is out of range; valid: a whole number >= 0"),
    (["inspect", "{run}", "--frames", "0"], "argument --frames: 0 is out of range; valid: a whole number >= 1"),
    (["inspect", "{run}", "--seed", "-1"], "argument --seed: -1 is out of range"),
    (["sweep", "x.yaml", "--cpus-per-trial", "0"], "argument --cpus-per-trial: 0 is out of range"),
    (["compare", "{tmp}/x.yaml", "--jobs", "0"], "--jobs: runs at a time, an integer >= 1 (or leave it out for one "
                                              "per core), got 0"),
    (["video", "{run}", "--out", "{tmp}/missing/v.gif"],
     "there is no folder {tmp}/missing; give a path in an existing folder"),
    (["video", "{run}", "--out", "{tmp}/v.txt"], "--out {tmp}/v.txt: expected a file ending in .mp4, .gif"),
    (["video", "{run}", "--out", "{tmp}/a_file/v.gif"], "{tmp}/a_file is a file, not a folder"),
    (["export", "{run}", "--out", "{tmp}/missing/actor.onnx"], "there is no folder {tmp}/missing"),
    (["export", "{run}", "--out", "{tmp}"], "--out {tmp}: is a directory; give a file path"),
    (["plot", "{run}", "--out", "{tmp}/missing/c.png"], "there is no folder {tmp}/missing"),
    (["plot", "{run}", "--out", "{tmp}/c.txt"], "--out {tmp}/c.txt: expected a file ending in .eps, "),
    (["inspect", "{run}", "--out", "{tmp}/a_file"], "--out {tmp}/a_file: is a file; give a folder"),
    (["inspect", "{run}", "--out", "{tmp}/missing/pictures"], "there is no folder {tmp}/missing"),
    (["compare", "{tmp}/x.yaml", "--out-dir", "{tmp}/a_file"], "--out-dir {tmp}/a_file: is a file; give a folder"),
    (["eval", "{tmp}/no-run"], "no checkpoint at {tmp}/no-run: give a run directory"),
], ids=lambda v: "-".join(v[0:1] + v[2:3]) if isinstance(v, list) else None)
def test_bad_argument_is_one_line_before_any_work(argv, message, runs, tmp_path, capsys):
    (tmp_path / "a_file").write_text("not a folder")
    (tmp_path / "x.yaml").write_text("compare:\n  seeds: [0]\n  learners:\n    a: {preset: pendulum}\n")
    before = sorted(tmp_path.rglob("*")), sorted((runs / "good").rglob("*"))
    fill = lambda s: s.format(run=runs / "good", tmp=tmp_path)
    assert fill(message) in refused(capsys, *map(fill, argv))
    assert (sorted(tmp_path.rglob("*")), sorted((runs / "good").rglob("*"))) == before  # nothing written anywhere


@contextlib.contextmanager
def as_a_user():
    """Files as a non-root user sees them: where this process is root, this thread runs without the capabilities
    that let root read and write past permissions (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH) until the block ends.
    The interpreter and the repository stay readable (root owns them); a chmod 000 or 555 folder is closed."""
    if os.geteuid() != 0:
        yield
        return
    libc = ctypes.CDLL(None, use_errno=True)

    class Header(ctypes.Structure):
        _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]

    class Data(ctypes.Structure):
        _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32), ("inheritable", ctypes.c_uint32)]

    header, data = Header(0x20080522, 0), (Data * 2)()  # _LINUX_CAPABILITY_VERSION_3; pid 0: this thread
    if not hasattr(libc, "capget") or libc.capget(ctypes.byref(header), data) != 0:
        pytest.skip("running as root, and capabilities cannot be dropped here (no capget): root writes anywhere")
    saved = data[0].effective
    data[0].effective &= ~(1 << 1 | 1 << 2)
    if libc.capset(ctypes.byref(header), data) != 0:
        pytest.skip("running as root, and capabilities cannot be dropped here (capset refused): root writes anywhere")
    try:
        yield
    finally:
        data[0].effective = saved
        assert libc.capset(ctypes.byref(header), data) == 0


LONG = "x" * 300  # over any file system's 255-byte name limit


@pytest.mark.parametrize("argv, message", [
    (["video", "{run}", "--out", "{ro}/v.gif"], "--out {ro}/v.gif: not writable (permission denied)"),
    (["export", "{run}", "--out", "{ro}/a.onnx"], "--out {ro}/a.onnx: not writable"),
    (["plot", "{run}", "--out", "{ro}/c.png"], "--out {ro}/c.png: not writable"),
    (["report", "{run}", "--out", "{ro}/r"], "cannot write the report to {ro}/r/report.html: Permission denied"),
    (["inspect", "{run}", "--out", "{ro}/i"], "not writable"),
    (["train", "pendulum", *TINY, "--run-dir", "{ro}/run"], "cannot make run directory {ro}/run: Permission denied"),
    (["train", "pendulum", *TINY, "run.out_dir={ro}"], "cannot make run directory {ro}/Pendulum-v1__sac__0__"),
    (["compare", "{tmp}/x.yaml", "--out-dir", "{ro}/cmp"], "--out-dir {ro}/cmp: not writable"),
    (["pretrain", "dino", "arch=tiny", "out_dir={ro}/d"], "cannot make out_dir {ro}/d: Permission denied"),
    (["video", "{run}", "--out", "/proc/v.gif"], "/proc/v.gif"),
    (["train", "pendulum", *TINY, "run.out_dir=/proc/x"], "cannot make run directory /proc/x/"),
    (["video", "{run}", "--out", "{closed}/v.gif"], "--out {closed}/v.gif: not writable (permission denied"),
    (["train", "pendulum", *TINY, "--run-dir", "{closed}/run"], "cannot make run directory {closed}/run: Permission"),
    (["plot", "{run}", "--out", "{closed}/sub/c.png"], "{closed}/sub"),
], ids=lambda v: "-".join(v[:1] + v[-2:-1]) if isinstance(v, list) else None)
def test_a_location_a_user_cannot_write_is_one_line_for_every_command(argv, message, runs, tmp_path, capsys):
    ro, closed = tmp_path / "ro", tmp_path / "closed"
    ro.mkdir(mode=0o555)
    closed.mkdir(mode=0o000)
    (tmp_path / "x.yaml").write_text("compare:\n  seeds: [0]\n  learners:\n    a: {preset: pendulum}\n")
    fill = lambda s: s.format(run=runs / "good", ro=ro, tmp=tmp_path, closed=closed)
    before = sorted((runs / "good").rglob("*"))
    with as_a_user():
        err = refused(capsys, *map(fill, argv))
    assert fill(message) in err
    assert list(ro.iterdir()) == [] and list(closed.iterdir()) == [] and sorted((runs / "good").rglob("*")) == before


@pytest.mark.parametrize("argv, message", [
    (["video", "{run}", "--out", "{tmp}/{long}.gif"], "--out {tmp}/{long}.gif: the name xxxxxxxxxxxxxxxxxxxxxxxx..."
                                                      " is 304 bytes long, over the 255 the file system allows"),
    (["export", "{run}", "--out", "{tmp}/{long}.onnx"], "is 305 bytes long, over the 255"),
    (["plot", "{run}", "--out", "{tmp}/{long}.png"], "is 304 bytes long"),
    (["compare", "{tmp}/x.yaml", "--out-dir", "{tmp}/{long}"], "--out-dir {tmp}/{long}: the name"),
    (["train", "pendulum", *TINY, "--run-dir", "{tmp}/{long}"], "run directory {tmp}/{long}: the name"),
    (["train", "pendulum", *TINY, "run.name={long}", "run.out_dir={tmp}"], "run directory {tmp}/{long}: the name"),
    (["pretrain", "dino", "arch=tiny", "out_dir={tmp}/{long}"], "out_dir {tmp}/{long}: the name"),
    (["report", "{run}", "--out", "{tmp}/{long}"], "File name too long"),
], ids=lambda v: "-".join(v[:1] + v[-2:-1])[:40] if isinstance(v, list) else None)
def test_a_name_longer_than_the_file_system_allows_is_one_line(argv, message, runs, tmp_path, capsys):
    (tmp_path / "x.yaml").write_text("compare:\n  seeds: [0]\n  learners:\n    a: {preset: pendulum}\n")
    before = sorted(tmp_path.iterdir())
    fill = lambda s: s.format(run=runs / "good", tmp=tmp_path, long=LONG)
    assert fill(message) in refused(capsys, *map(fill, argv))
    assert sorted(tmp_path.iterdir()) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")
def test_output_into_a_folder_without_write_permission_is_one_line(runs, tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    try:
        err = refused(capsys, "export", runs / "good", "--out", locked / "a.onnx")
        assert f"--out {locked / 'a.onnx'}: not writable" in err
    finally:
        locked.chmod(0o700)
    assert list(locked.iterdir()) == []


# --------------------------------------------------------------------------- a non-finite policy
@pytest.mark.parametrize("command", ["eval", "video", "export", "inspect"])
def test_a_policy_of_nan_weights_is_refused_by_every_command(command, runs, capsys):
    before = sorted((runs / "nan").iterdir())
    err = refused(capsys, command, runs / "nan", *(["--episodes", "1"] if command == "eval" else []))
    assert f"{runs / 'nan' / 'checkpoint.pt'}: the policy's weights hold NaN or inf (trunk.0.weight, " in err
    assert sorted((runs / "nan").iterdir()) == before  # no video.mp4, actor.onnx or inspect/


def test_softac_load_refuses_nan_weights_and_predict_a_nan_action(runs):
    with pytest.raises(softac.policy.NonFinitePolicy, match="the policy's weights hold NaN or inf"):
        softac.load(runs / "nan")
    agent = softac.load(runs / "good")
    obs = np.array([1.0, 0.0, 0.0], np.float32)
    assert np.isfinite(agent.predict(obs, deterministic=True)[0]).all()
    with pytest.raises(softac.policy.NonFinitePolicy, match="predict: the policy's action is NaN or inf: its "
                                                            "weights are finite, so the observation holds NaN"):
        agent.predict(np.array([np.nan, 0.0, 0.0], np.float32), deterministic=True)
    with torch.no_grad():
        next(agent.learner.actor.parameters()).fill_(float("inf"))
    with pytest.raises(softac.policy.NonFinitePolicy, match=r"its weights hold NaN or inf \(trunk.0.weight\)"):
        agent.predict(obs, deterministic=True)


@pytest.mark.parametrize("command, message", [
    ("eval", "evaluation episode 0 (seed 10000000), step 0: the policy's action is NaN or inf: its weights are finite"),
    ("export", "the actor's actions on sample observations hold NaN or inf; no model written"),
])
def test_finite_weights_whose_actions_overflow_are_refused_too(command, message, runs, capsys):
    before = sorted((runs / "overflow").iterdir())
    assert message in refused(capsys, command, runs / "overflow", *(["--episodes", "1"] if command == "eval" else []))
    assert sorted((runs / "overflow").iterdir()) == before  # no actor.onnx, no temporary file


# --------------------------------------------------------------------------- the memory checks
@pytest.mark.parametrize("overrides", [["algo.hidden_sizes=[100000, 100000]"], ["algo.batch_size=50000000"],
                                       ["algo.n_critics=100", "algo.hidden_sizes=[20000, 20000]"]],
                         ids=["wide", "batch", "critics"])
def test_networks_too_large_for_the_machine_are_refused_before_they_are_built(overrides, tmp_path, capsys,
                                                                            monkeypatch):
    from softac.algos import memory

    monkeypatch.setattr(memory, "memory_bytes", lambda device: 16 * 2**30)  # a 16 GiB machine
    err = refused(capsys, "train", "pendulum", *overrides, "run.total_steps=1", "--run-dir", tmp_path / "run")
    assert "need at least" in err and "and this machine has 16.0 GiB; give smaller algo.hidden_sizes" in err
    assert not (tmp_path / "run").exists()


def test_the_network_memory_check_never_refuses_what_fits():
    """The bound counts what a built learner holds at least: the parameters of its actor and critics."""
    from softac.algos import make_algo
    from softac.algos.memory import learner_bytes

    cfg = load_config("pendulum", ["algo.hidden_sizes=[300, 200]", "algo.n_critics=3"])
    space = gym.spaces.Dict({"obs": gym.spaces.Box(-1, 1, (3,), np.float32)})
    algo = make_algo(cfg.algo, space, 1)
    params = sum(p.numel() for net in (algo.actor, algo.critic, algo.critic_target) for p in net.parameters())
    assert params * 4 <= learner_bytes(cfg.algo, space, 1) <= 4 * params * 4 + 256 * 500 * 4 * 4 * 4


def test_more_env_processes_than_the_machine_runs_is_one_line(monkeypatch):
    from softac.envs import make

    monkeypatch.setattr("softac.device.memory_bytes", lambda device: 2 * 2**30)
    with pytest.raises(ConfigError, match=r"env.n_envs: 1,000 env processes are more than this machine can run "
                                          r"\(64 MiB each in 2.0 GiB of memory\); valid here: at most 32"):
        make.check_env_processes(1000)
    make.check_env_processes(32)


# --------------------------------------------------------------------------- the replay's memory check
def _allocated(buffer) -> int:
    """Bytes of every array the buffer holds but the batch it samples into (``_out``, ``_idx``)."""
    total = 0
    for name, value in vars(buffer).items():
        for v in (value.values() if isinstance(value, dict) else [value]):
            if isinstance(v, torch.Tensor) and name != "_idx":
                total += v.numel() * v.element_size()
            elif isinstance(v, np.ndarray) and v.ndim == 1 and len(v) >= buffer.capacity:
                total += v.nbytes
    return total


@pytest.mark.parametrize("kind", ["plain", "frames", "hindsight"])
def test_replay_memory_check_counts_exactly_what_it_allocates(kind, monkeypatch):
    from softac.buffers import replay
    from softac.buffers.frames import FrameReplayBuffer
    from softac.buffers.her import HindsightReplayBuffer
    from softac.envs.goal import GoalSpec

    box = lambda *shape, dtype=np.float32: gym.spaces.Box(0, 255, shape, dtype)
    if kind == "frames":
        space = gym.spaces.Dict({"image": box(4, 16, 16, dtype=np.uint8), "state": box(5)})
        make = lambda: FrameReplayBuffer(500, space, 2, 0.99, 8, frame_keys=("image",))
    elif kind == "hindsight":
        space = gym.spaces.Dict({"observation": box(6), "achieved_goal": box(2), "desired_goal": box(2)})
        goal = GoalSpec(lambda a, d: -(a - d).abs().sum(-1), lambda a, d: (a - d).abs().sum(-1) < 0.1, True)
        make = lambda: HindsightReplayBuffer(500, space, 2, 0.99, 8, goal, n_envs=2)
    else:
        space = gym.spaces.Dict({"obs": box(3)})
        make = lambda: replay.ReplayBuffer(500, space, 1, 0.99, 8)
    monkeypatch.setattr(replay, "memory_bytes", lambda device: None)
    need = _allocated(make())
    monkeypatch.setattr(replay, "memory_bytes", lambda device: need)
    make()  # exactly fits
    monkeypatch.setattr(replay, "memory_bytes", lambda device: need - 1)
    with pytest.raises(ConfigError, match=r"buffer.capacity: 500 transitions need .* valid here: at most about 499"):
        make()



def test_a_refused_new_run_leaves_not_even_the_parent_folders_it_made(tmp_path, monkeypatch, capsys):
    from softac.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["train", "pendulum", "env.id=Nope-v0", "--run-dir", "a/b/run"]) == 2
    assert main(["train", "pendulum", "buffer.capacity=1e12", "run.out_dir=results-new"]) == 2
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "kept").mkdir()
    assert main(["train", "pendulum", "env.id=Nope-v0", "--run-dir", "kept/new/run"]) == 2
    assert [p.name for p in tmp_path.iterdir()] == ["kept"] and list((tmp_path / "kept").iterdir()) == []


# --------------------------------------------------------------------------- agent.save
def test_agent_save_writes_the_current_weights_and_never_over_a_runs_files(runs, tmp_path):
    from softac.store import RunLock

    agent = softac.load(runs / "good")
    with torch.no_grad():
        for p in agent.learner.actor.parameters():
            p.add_(1.0)
    saved = softac.load(agent.save(tmp_path / "changed.pt"))
    for a, b in zip(agent.learner.actor.parameters(), saved.learner.actor.parameters()):
        assert torch.equal(a, b)  # the weights as they are, not as they were loaded
    # Another run's checkpoint (or any of its files) is never replaced, nor anything in a run in use.
    other = tmp_path / "other"
    shutil.copytree(runs / "good", other)
    before = (other / "checkpoint.pt").read_bytes()
    for name in ("checkpoint.pt", "best.pt"):
        with pytest.raises(ConfigError, match=f"save: {other / name} is a run's own {name}; an agent is never"):
            agent.save(other / name)
    lock = RunLock(other)
    try:
        with pytest.raises(ConfigError, match=f"is in run directory {other}, which another process is training"):
            agent.save(other / "agent.pt")
    finally:
        lock.release()
    assert (other / "checkpoint.pt").read_bytes() == before and not (other / "agent.pt").exists()
    # A path under a file, and NaN weights: one line, nothing written.
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(ConfigError, match=f"save: cannot make the folder of .*: {tmp_path / 'a_file'} is a file"):
        agent.save(tmp_path / "a_file" / "sub" / "agent.pt")
    with torch.no_grad():
        next(agent.learner.actor.parameters()).fill_(float("nan"))
    with pytest.raises(ConfigError, match="the learner's state holds NaN or inf"):
        agent.save(tmp_path / "nan.pt")
    assert not (tmp_path / "nan.pt").exists()


# --------------------------------------------------------------------------- accepted before, and wrong
@pytest.fixture
def damaged(runs, tmp_path):
    """Copies of the good run with a config holding NaN, an empty eval.csv, an eval.csv that is not UTF-8 and one
    with a cell that is no number; and YAML files with a learner that is a number, a bad number, bytes not UTF-8."""
    def copy(name, edit):
        shutil.copytree(runs / "good", tmp_path / name)
        edit(tmp_path / name)
    copy("nan-config", lambda d: (d / "config.yaml").write_text((d / "config.yaml").read_text()
                                                                 .replace("tau: 0.005", "tau: .nan")))
    copy("no-evals", lambda d: (d / "eval.csv").write_text((d / "eval.csv").read_text().splitlines()[0] + "\n"))
    copy("not-utf8", lambda d: (d / "eval.csv").write_bytes((d / "eval.csv").read_bytes() + b"300,\xff\n"))
    copy("not-number", lambda d: (d / "eval.csv").write_bytes((d / "eval.csv").read_bytes().replace(b"\n200,",
                                                                                                  b"\n200,x", 1)))
    (tmp_path / "algo5.yaml").write_text("extends: pendulum\nalgo: 5\n")
    (tmp_path / "bad-number.yaml").write_text("extends: pendulum\nrun:\n  seed: one\n")
    (tmp_path / "not-utf8.yaml").write_bytes(b"extends: pendulum\nrun:\n  seed: 1 \xff\n")
    return tmp_path


@pytest.mark.parametrize("argv, message", [
    (["train", "--resume", "{run}", "--force"], "--resume goes on with the run in {run} and --force replaces it"),
    (["eval", "{run}", "env.bipedal.terrain=random"], "env.bipedal.terrain=random: env.bipedal applies to "
                                                      "BipedalWalker only, and this run's env is Pendulum-v1"),
    (["export", "{run}", "--out", "{tmp}/a.txt"], "--out {tmp}/a.txt: expected a file ending in .onnx"),
    (["report", "{tmp}/nan-config", "--out", "{tmp}/r"], "{tmp}/nan-config/config.yaml: algo.tau is NaN"),
    (["plot", "{tmp}/no-evals", "--out", "{tmp}/c.png"], "{tmp}/no-evals has no evaluation yet (eval.csv holds no"),
    (["plot", "{tmp}/not-utf8", "--out", "{tmp}/c.png"], "{tmp}/not-utf8/eval.csv, line 3: not UTF-8 text"),
    (["report", "{tmp}/not-number", "--out", "{tmp}/r"], "{tmp}/not-number/eval.csv, line 2: return_mean='x"),
    (["train", "{tmp}/algo5.yaml"], "{tmp}/algo5.yaml, line 2: algo: expected a learner name or a mapping, got 5"),
    (["train", "{tmp}/bad-number.yaml"], "{tmp}/bad-number.yaml, line 3: run.seed: expected int, got 'one'"),
    (["train", "{tmp}/not-utf8.yaml"], "{tmp}/not-utf8.yaml, line 3: not a YAML file (not UTF-8 text"),
], ids=["resume-force", "other-task-option", "export-txt", "report-nan", "plot-empty", "csv-utf8", "csv-number",
        "yaml-algo", "yaml-number", "yaml-utf8"])
def test_what_was_accepted_and_wrong_is_one_line(argv, message, runs, damaged, capsys):
    fill = lambda s: s.format(run=runs / "good", tmp=damaged)
    before = sorted((runs / "good").rglob("*"))
    assert fill(message) in refused(capsys, *map(fill, argv))
    assert sorted((runs / "good").rglob("*")) == before and not (damaged / "r").exists()
    assert not (damaged / "c.png").exists() and not (damaged / "a.txt").exists()


def test_the_python_api_refuses_bad_arguments_in_one_line(runs, tmp_path):
    agent = softac.load(runs / "good")
    obs = np.zeros(3, np.float32)
    for call, message in ((lambda: agent.predict(np.zeros((0, 3), np.float32)),
                           r"predict: observation 'obs' is an empty batch \(0, 3\); give at least one"),
                          (lambda: agent.predict(obs, deterministic="no"),
                           "predict: deterministic must be True or False, got 'no'"),
                          (lambda: agent.predict(obs.astype(np.complex64)),
                           r"predict: observation 'obs' holds complex64 values; the env's 'obs' is float32"),
                          (lambda: agent.learn(10, callbacks=5), "learn: callback 5 is not a softac.Callback")):
        with pytest.raises(ValueError, match=message) as e:
            call()
        assert "\n" not in str(e.value)
    assert agent.run_dir is None  # the refused learn made no run


def test_a_loaded_agent_trained_in_a_new_directory_resumes_there(runs, tmp_path):
    """Its checkpoint carries the evaluations of the run it was loaded from too; only this directory's rows are
    checked against its logs on resume."""
    agent = softac.load(runs / "good", run_dir=tmp_path / "b")
    agent.learn(100)
    agent.close()
    assert main(["train", "--resume", str(tmp_path / "b"), "run.total_steps=400"]) == 0
    assert [r["step"] for r in csv.DictReader(open(tmp_path / "b" / "eval.csv"))] == ["300", "400"]
