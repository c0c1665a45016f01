"""What a newcomer meets first: an SB3 script's names, another package's env objects, envs without a time limit,
GIFs, optional extras that are not installed, and the commands that test a run with run settings."""

from __future__ import annotations

import shlex
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

import softac
from softac.cli import main
from softac.config import ConfigError, apply_overrides, from_dict, load_config
from softac.envs.parking import POINT_GOAL_ID

TINY = dict(learning_starts=50, hidden_sizes=(16, 16), batch_size=16, compile="off",
            run={"eval_every": 10_000, "eval_episodes": 1, "log_every": 100}, buffer={"capacity": 1000})

PACKAGE = "softac_newcomer_pkg"
PACKAGE_SOURCE = textwrap.dedent('''
    import gymnasium as gym
    import numpy as np


    class Drift(gym.Env):
        """One coordinate pushed toward 0; actions in [-1, 1], 25-step episodes (its registration's limit)."""

        metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

        def __init__(self, render_mode=None):
            self.observation_space = gym.spaces.Box(-5.0, 5.0, (1,), np.float32)
            self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
            self.render_mode = render_mode

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.x = float(self.np_random.uniform(-2, 2))
            return np.array([self.x], np.float32), {}

        def step(self, action):
            self.x = float(np.clip(self.x + 0.2 * float(action[0]), -5, 5))
            return np.array([self.x], np.float32), -abs(self.x), False, False, {}


    gym.register(id="NewcomerDrift-v0", entry_point=f"{__name__}:Drift", max_episode_steps=25)
''')


@pytest.fixture
def package(tmp_path, monkeypatch):
    """Another package's env module, importable from the working directory."""
    (tmp_path / f"{PACKAGE}.py").write_text(PACKAGE_SOURCE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop(PACKAGE, None)
    import importlib

    yield importlib.import_module(PACKAGE)
    sys.modules.pop(PACKAGE, None)
    gym.registry.pop("NewcomerDrift-v0", None)


class Endless(gym.Env):
    """An env of one's own with no time limit whose episodes never end (a guard stops a test that would hang)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode=None):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.render_mode, self.steps = render_mode, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.steps += 1
        if self.steps > 5000:
            raise RuntimeError("the episode never ended and nothing stopped it")
        return np.zeros(2, np.float32), 0.0, False, False, {}

    def render(self):
        return np.zeros((8, 8, 3), np.uint8)


# --------------------------------------------------------------------------- run directories and env.imports
def test_an_env_instance_names_the_run_directory_and_records_its_module(package, tmp_path):
    agent = softac.SAC(gym.make("NewcomerDrift-v0"), **TINY)
    assert agent.config.env.id == "NewcomerDrift-v0" and agent.config.env.imports == (PACKAGE,)
    agent.learn(60)
    assert agent.run_dir.name.startswith("NewcomerDrift-v0__sac__0__")
    saved = yaml.safe_load((agent.run_dir / "config.yaml").read_text())["env"]
    assert saved["id"] == "NewcomerDrift-v0" and saved["imports"] == [PACKAGE]
    agent.close()


def test_a_module_colon_id_makes_no_colon_in_the_run_directory(package, tmp_path):
    cfg = load_config("pendulum", [f"env.id={PACKAGE}:NewcomerDrift-v0", "run.name=null"])
    from softac.train.loop import run_dir_for

    name = run_dir_for(cfg).name
    assert ":" not in name and name.startswith("NewcomerDrift-v0__sac__0__")


def test_a_run_of_an_env_object_evaluates_where_its_module_was_never_imported(package, tmp_path, capsys):
    agent = softac.SAC(gym.make("NewcomerDrift-v0"), run_dir=tmp_path / "run", **TINY).learn(60)
    agent.close()
    sys.modules.pop(PACKAGE)  # as in a new process: the module unimported, its env unregistered
    gym.registry.pop("NewcomerDrift-v0")
    assert main(["eval", "run", "--episodes", "1"]) == 0, capsys.readouterr().err
    assert "NewcomerDrift-v0 sac policy at 60 env steps" in capsys.readouterr().out


# --------------------------------------------------------------------------- episodes that never end
def test_an_episode_that_never_ends_is_one_line_in_training_evaluation_and_video(tmp_path, monkeypatch):
    from softac.envs import wrappers
    from softac.video import record

    monkeypatch.setattr(wrappers, "UNENDING_STEPS", 300)
    words = "has run 300 steps without ending, and the env has no time limit; set env.max_episode_steps=N"
    agent = softac.SAC(Endless, run_dir=tmp_path / "run", **TINY)
    with pytest.raises(ConfigError) as e:
        agent.learn(400)  # training: the episode begun at step 0 reaches 300
    assert words in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ConfigError, match=words):
        softac.evaluate_policy(agent, n_episodes=1)
    with pytest.raises(ConfigError, match=words):
        record(agent.learner.actor, agent.config.env, tmp_path / "v.gif", max_frames=10_000, factory=Endless)
    agent.close()
    # The fix the line names: a time limit ends each episode.
    capped = softac.SAC(Endless, run_dir=tmp_path / "capped", env={"max_episode_steps": 100}, **TINY)
    assert softac.evaluate_policy(capped, n_episodes=1, return_episode_rewards=True)[1] == [100]
    capped.close()


# --------------------------------------------------------------------------- GIFs
def test_a_gif_keeps_every_other_frame_with_its_delay(tmp_path):
    from PIL import Image

    from softac.video import write

    frames = [np.full((8, 8, 3), 4 * i, np.uint8) for i in range(41)]  # 41 different frames
    write(tmp_path / "v.gif", frames, fps=10)
    gif = Image.open(tmp_path / "v.gif")
    delays = []
    for i in range(gif.n_frames):
        gif.seek(i)
        delays.append(gif.info["duration"])
    assert gif.n_frames == 21 and delays == [200] * 21  # frames[::2], each two frame times at 10 fps


def test_softac_video_gif_plays_for_the_episodes_length(tmp_path):
    from PIL import Image

    agent = softac.SAC("Pendulum-v1", run_dir=tmp_path / "run", **TINY)
    path = agent.save(tmp_path / "agent")
    agent.close()
    assert main(["video", str(path), "env.max_episode_steps=40", "--out", str(tmp_path / "v.gif"), "--fps", "25"]) == 0
    gif = Image.open(tmp_path / "v.gif")
    total = 0
    for i in range(gif.n_frames):
        gif.seek(i)
        assert gif.info["duration"] >= 80  # two frame times at 25 fps, or frames merged into one
        total += gif.info["duration"]
    assert total == 21 * 80  # 41 frames (40 steps), every other one shown for 2 / 25 s


# --------------------------------------------------------------------------- run settings in eval, video, export, tests
@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("saved")
    agent = softac.SAC("Pendulum-v1", run_dir=tmp / "run", **TINY).learn(60)
    agent.close()
    return tmp / "run"


def test_eval_video_and_export_take_run_settings(saved_run, tmp_path, capsys):
    threads = torch.get_num_threads()
    try:
        assert main(["eval", str(saved_run), "run.threads=1", "run.device=cpu", "run.progress=false",
                     "--episodes", "1"]) == 0
        assert "over 1 episodes" in capsys.readouterr().out
        assert main(["video", str(saved_run), "run.threads=1", "env.max_episode_steps=10",
                     "--out", str(tmp_path / "v.mp4")]) == 0
        assert main(["export", str(saved_run), "run.threads=1", "--out", str(tmp_path / "a.onnx")]) == 0
        assert (tmp_path / "a.onnx").exists()
        assert main(["eval", str(saved_run), "run.threads=-1", "--episodes", "1"]) == 2
        assert "run.threads" in capsys.readouterr().err
        assert main(["eval", str(saved_run), "run.seed=3", "--episodes", "1"]) == 2
        err = capsys.readouterr().err
        assert "a test changes the env only (and run settings" in err and "run.threads" in err
    finally:
        torch.set_num_threads(threads)


def test_a_comparisons_test_takes_run_settings(saved_run):
    from softac.final_tests import parse_tests, run_test

    threads = torch.get_num_threads()
    try:
        (test,) = parse_tests({"own": {"run.threads": 1, "episodes": 1}}, "compare.tests")
        assert test.run == (("run.threads", 1),) and test.overrides == ()
        assert run_test(saved_run, test)["episodes"] == 1
        with pytest.raises(ConfigError, match="compare.tests.bad: .*run.device"):
            parse_tests({"bad": {"run.device": "nodevice"}}, "compare.tests")
    finally:
        torch.set_num_threads(threads)


# --------------------------------------------------------------------------- one line instead of a traceback
def test_export_without_onnxruntime_names_the_install(saved_run, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import onnxruntime raises ModuleNotFoundError
    assert main(["export", str(saved_run), "--out", str(tmp_path / "a.onnx")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: softac export: onnxruntime is not installed (an optional dependency): " \
                  "pip install 'softac[export]'"
    assert not (tmp_path / "a.onnx").exists()


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"softac {softac.__version__}"


def test_a_mujoco_video_without_a_display_renders_with_egl_and_says_so(tmp_path, monkeypatch):
    from softac.video import MUJOCO_GL_NOTE, record

    for name in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL"):
        monkeypatch.setenv(name, "")  # restored (or removed) after the test
        monkeypatch.delenv(name)
    agent = softac.SAC("InvertedPendulum-v5", run_dir=tmp_path / "run", **TINY)
    info = record(agent.learner.actor, agent.config.env, tmp_path / "v.mp4", max_frames=3)
    assert info["frames"] == 3 and info["note"] == MUJOCO_GL_NOTE and "MUJOCO_GL=egl" in MUJOCO_GL_NOTE
    agent.close()


def test_a_mujoco_video_without_an_opengl_platform_is_one_line_naming_the_setting(tmp_path, monkeypatch):
    from softac.video import record

    monkeypatch.setenv("MUJOCO_GL", "no-such-platform")
    agent = softac.SAC("InvertedPendulum-v5", run_dir=tmp_path / "run", **TINY)
    with pytest.raises(ConfigError) as e:
        record(agent.learner.actor, agent.config.env, tmp_path / "v.mp4", max_frames=3)
    assert "video: MuJoCo found no OpenGL platform with MUJOCO_GL=no-such-platform" in str(e.value)
    assert "set MUJOCO_GL=egl" in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "v.mp4").exists()
    agent.close()


def test_a_task_section_that_does_not_fit_the_env_says_how_to_drop_it(tmp_path, capsys):
    args = ["train", "parking-sac-her", f"env.id={POINT_GOAL_ID}", "run.total_steps=60", "algo.learning_starts=30",
            "algo.hidden_sizes=[16,16]", "algo.batch_size=16", "run.eval_episodes=1", "run.progress=false",
            "algo.compile=off"]
    assert main([*args, "--run-dir", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip()
    assert "env.parking applies to" in err and "env.parking=null" in err and "preset her" in err and "\n" not in err
    assert main([*args, "env.parking=null", "--run-dir", str(tmp_path / "b")]) == 0


def test_the_her_preset_trains_any_goal_env_with_compute_reward(tmp_path, capsys):
    """A GoalEnv of one's own that has compute_reward only (no softac goal spec): the preset relabels with it."""
    from softac.train import train

    class Reach(gym.Env):
        def __init__(self, render_mode=None):
            box = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
            self.observation_space = gym.spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
            self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

        def compute_reward(self, achieved, desired, info):
            return -(np.linalg.norm(np.asarray(achieved) - np.asarray(desired), axis=-1) > 0.1).astype(np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.pos, self.goal = self.np_random.uniform(-1, 1, (2, 2)).astype(np.float32)
            self.t = 0
            return self._obs(), {}

        def _obs(self):
            return {"observation": self.pos.copy(), "achieved_goal": self.pos.copy(), "desired_goal": self.goal.copy()}

        def step(self, action):
            self.pos = np.clip(self.pos + 0.1 * np.asarray(action, np.float32), -1, 1).astype(np.float32)
            self.t += 1
            return self._obs(), float(self.compute_reward(self.pos, self.goal, {})), False, self.t >= 20, {}

    cfg = load_config("her", ["run.total_steps=120", "algo.learning_starts=60", "algo.hidden_sizes=[16,16]",
                              "algo.batch_size=16", "run.eval_episodes=1", "run.progress=false", "algo.compile=off"])
    assert cfg.buffer.her_strategy == "future" and cfg.algo.actor_keys == ("observation", "desired_goal")
    res = train(cfg, run_dir=tmp_path / "run", env=Reach)
    assert res.steps == 120 and res.final_eval["length_mean"] == 20
    capsys.readouterr()
    assert main(["presets"]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.split()[0] == "her")
    assert "SAC + HER for any goal-conditioned env with compute_reward" in line


# --------------------------------------------------------------------------- SB3's names
def test_sb3_constructor_names_become_softacs_keys(tmp_path):
    import torch.nn as nn

    agent = softac.SAC("MlpPolicy", "Pendulum-v1", learning_rate=1e-3, buffer_size=5000, learning_starts=100,
                       batch_size=64, tau=0.01, gamma=0.98, train_freq=4, gradient_steps=8, ent_coef="auto_0.1",
                       target_entropy="auto", policy_kwargs=dict(net_arch=[64, 64], activation_fn=nn.Tanh),
                       tensorboard_log=str(tmp_path / "tb"), verbose=0, seed=3, device="cpu")
    want = from_dict(apply_overrides({}, [
        ("algo.lr_actor", 1e-3), ("algo.lr_critic", 1e-3), ("algo.lr_alpha", 1e-3), ("buffer.capacity", 5000),
        ("algo.learning_starts", 100), ("algo.batch_size", 64), ("algo.tau", 0.01), ("algo.gamma", 0.98),
        ("algo.update_every", 4), ("algo.gradient_steps", 2), ("algo.learn_alpha", True), ("algo.alpha", 0.1),
        ("algo.target_entropy", None), ("algo.hidden_sizes", [64, 64]), ("algo.activation", "tanh"),
        ("run.out_dir", str(tmp_path / "tb")), ("run.progress", False), ("run.seed", 3), ("run.device", "cpu")]))
    assert agent.config == want  # config.yaml shows softac's keys
    fixed = softac.SAC("Pendulum-v1", ent_coef=0.05, gradient_steps=-1).config.algo
    assert (fixed.learn_alpha, fixed.alpha, fixed.gradient_steps) == (False, 0.05, 1)
    assert softac.SAC("Pendulum-v1", ent_coef="auto").config.algo.alpha == 1.0  # SB3 starts a learned alpha at 1
    td3 = softac.TD3("Pendulum-v1", learning_rate=2e-3, target_policy_noise=0.3, policy_kwargs=dict(net_arch=dict(
        pi=[32, 32], qf=[32, 32]))).config.algo
    assert (td3.lr_actor, td3.lr_critic, td3.target_noise, td3.hidden_sizes) == (2e-3, 2e-3, 0.3, (32, 32))
    ppo = softac.PPO("Pendulum-v1", learning_rate=1e-4, n_steps=256, ent_coef=0.01).config.algo
    assert (ppo.lr, ppo.n_steps, ppo.ent_coef) == (1e-4, 256, 0.01)


def get_linear_fn(start: float, end: float, end_fraction: float):
    """SB3's get_linear_fn (stable_baselines3.common.utils), of progress_remaining: start to end over end_fraction
    of the run, then end."""
    return lambda r: end if 1 - r > end_fraction else start + (1 - r) * (end - start) / end_fraction


def test_sb3_learning_rate_schedules_become_softacs(tmp_path):
    lin = softac.SAC("Pendulum-v1", learning_rate=get_linear_fn(1e-3, 1e-4, 1.0)).config.algo
    assert (lin.lr_actor, lin.lr_schedule, lin.lr_floor) == (pytest.approx(1e-3), "linear", pytest.approx(0.1))
    cos = softac.PPO("Pendulum-v1", learning_rate=lambda r: 3e-4 * (1 - np.cos(np.pi * r)) / 2).config.algo
    assert (cos.lr, cos.lr_schedule, cos.lr_floor) == (pytest.approx(3e-4), "cosine", pytest.approx(0.0, abs=1e-9))
    assert softac.SAC("Pendulum-v1", learning_rate=lambda r: 5e-4).config.algo.lr_schedule == "constant"
    with pytest.raises(ConfigError, match="not one softac has: algo.lr_schedule is linear or cosine"):
        softac.SAC("Pendulum-v1", learning_rate=get_linear_fn(1e-3, 0.0, 0.5))  # reaches 0 half-way


@pytest.mark.parametrize("make, words", [
    (lambda: softac.SAC("CnnPolicy", "Pendulum-v1"), "which is SB3's MlpPolicy; softac's networks follow"),
    (lambda: softac.SAC("Pendulum-v1", train_freq=4), "give gradient_steps a multiple of train_freq"),
    (lambda: softac.SAC("Pendulum-v1", train_freq=(1, "episode")), "not at episode ends"),
    (lambda: softac.SAC("Pendulum-v1", ent_coef="auto_x"), "'auto_<start>'"),
    (lambda: softac.SAC("Pendulum-v1", use_sde=True), "use_sde: no softac equivalent"),
    (lambda: softac.SAC("Pendulum-v1", policy_kwargs=dict(net_arch=dict(pi=[64], qf=[256]))),
     "share one algo.hidden_sizes"),
    (lambda: softac.SAC("Pendulum-v1", policy_kwargs=dict(features_extractor_class=object)),
     "policy_kwargs.features_extractor_class: softac has no such network setting"),
    (lambda: softac.TD3("Pendulum-v1", action_noise=object()), "softac's TD3 and DDPG make their own exploration"),
    (lambda: softac.SAC("Pendulum-v1", learning_rate=lambda r: 1 / 0), "the schedule raised ZeroDivisionError"),
])
def test_sb3_names_softac_lacks_are_one_line_saying_what_to_use(tmp_path, monkeypatch, make, words):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as e:
        make()
    assert words in str(e.value) and "\n" not in str(e.value)
    assert list(tmp_path.iterdir()) == []


def test_sb3s_her_replay_buffer_is_softacs_hindsight_replay():
    try:
        from stable_baselines3 import HerReplayBuffer
    except ImportError:  # the bench extra: the class is known by its name
        HerReplayBuffer = type("HerReplayBuffer", (), {})

    agent = softac.SAC("MultiInputPolicy", POINT_GOAL_ID, replay_buffer_class=HerReplayBuffer,
                       replay_buffer_kwargs=dict(n_sampled_goal=2, goal_selection_strategy="final"))
    assert (agent.config.buffer.her_strategy, agent.config.buffer.her_k) == ("final", 2)
    with pytest.raises(ConfigError, match="'MultiInputPolicy' or no policy name"):
        softac.SAC("MlpPolicy", POINT_GOAL_ID)


def test_sb3_learn_and_evaluate_policy_names(tmp_path):
    agent = softac.SAC("Pendulum-v1", **TINY)
    agent.learn(total_timesteps=60, progress_bar=False, log_interval=4, run_dir=tmp_path / "mine")
    assert agent.run_dir == tmp_path / "mine" and agent.num_timesteps == 60
    agent.learn(total_timesteps=40, reset_num_timesteps=False, run_dir=tmp_path / "mine")
    assert agent.num_timesteps == 100 and sorted(p.name for p in tmp_path.iterdir()) == ["mine"]
    for bad, words in [(dict(log_interval=10), "run={'log_every': N}"),
                       (dict(reset_num_timesteps=True), "later learn goes on with the same run"),
                       (dict(run_dir=tmp_path / "other"), "this agent trains in"),
                       (dict(tb_log_name="SAC"), "RUN/tb/")]:
        with pytest.raises(ConfigError, match=words):
            agent.learn(10, **bad)
    assert agent.num_timesteps == 100
    env = agent.get_env()
    assert agent.env is env and isinstance(env, gym.Env) and env.spec.id == "Pendulum-v1"
    obs, _ = env.reset(seed=0)
    assert agent.predict(obs, deterministic=True)[0].shape == (1,)
    assert agent.policy is agent.learner.actor
    mean, std = softac.evaluate_policy(agent, env, n_eval_episodes=2, deterministic=True, warn=False)
    assert (mean, std) == pytest.approx(softac.evaluate_policy(agent, "Pendulum-v1", n_episodes=2))
    with pytest.raises(AssertionError, match="< reward_threshold"):
        softac.evaluate_policy(agent, n_eval_episodes=1, reward_threshold=1e9)
    with pytest.raises(ConfigError, match="softac video"):
        softac.evaluate_policy(agent, render=True)
    agent.close()


def test_sb3s_own_evaluate_policy_takes_the_agent_and_its_env(tmp_path):
    evaluate_policy = pytest.importorskip("stable_baselines3.common.evaluation").evaluate_policy  # softac[bench]

    agent = softac.SAC("Pendulum-v1", run_dir=tmp_path / "run", **TINY)
    mean, _ = evaluate_policy(agent, agent.get_env(), n_eval_episodes=1)
    assert np.isfinite(mean)
    agent.close()


# --------------------------------------------------------------------------- what people look at
def _eval_run(path, cfg: dict, rows: list[dict], metrics=()) -> None:
    path.mkdir(parents=True)
    (path / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    cols = list(rows[0])
    (path / "eval.csv").write_text(",".join(cols) + "\n" + "".join(",".join(str(r[c]) for c in cols) + "\n"
                                                                   for r in rows))
    (path / "env_spec.yaml").write_text(yaml.safe_dump({"metrics": [
        {"info_key": k, "name": n, "label": n, "percent": True} for k, n in metrics]}))


@pytest.fixture
def drawn(monkeypatch):
    from softac import plot

    figs, save = [], plot.save_figure
    monkeypatch.setattr(plot, "save_figure", lambda fig, out, title: (figs.append(fig), save(fig, out, title))[1])
    return figs


def test_plot_shows_a_goal_tasks_success_beside_the_return_and_any_column_asked_for(tmp_path, drawn, capsys):
    from softac.config import to_dict

    cfg = to_dict(load_config("her"))
    rows = [{"step": 1000 * (i + 1), "return_mean": r, "success_rate": s, "crash_rate": c, "time": i + 1}
            for i, (r, s, c) in enumerate([(-30, 0.0, 0.5), (-10, 0.5, 0.25), (-5, 1.0, 0.0)])]
    _eval_run(tmp_path / "goal", cfg, rows, [("is_success", "success_rate"), ("crashed", "crash_rate")])
    assert main(["plot", str(tmp_path / "goal"), "--out", str(tmp_path / "c.png")]) == 0
    fig = drawn[-1]
    panels = [ax for ax in fig.axes if ax.lines]
    assert [ax.get_ylabel() for ax in panels] == ["eval return (deterministic policy)"] * 2 + ["eval success rate (%)"] * 2
    assert np.allclose(panels[2].lines[0].get_ydata(), [0, 50, 100])
    assert main(["plot", str(tmp_path / "goal"), "--metric", "crash_rate", "--out", str(tmp_path / "d.png")]) == 0
    panels = [ax for ax in drawn[-1].axes if ax.lines]
    assert [ax.get_ylabel() for ax in panels] == ["eval crash rate (%)"] * 2
    assert np.allclose(panels[0].lines[0].get_ydata(), [50, 25, 0])
    capsys.readouterr()
    assert main(["plot", str(tmp_path / "goal"), "--metric", "succes_rate", "--out", str(tmp_path / "e.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("error: --metric succes_rate: the runs' evaluations (eval.csv) have no such column; valid: "
                   "crash_rate, return_mean, success_rate")


def _tick_labels(ax) -> list[str]:
    ax.figure.canvas.draw()
    lo, hi = sorted(ax.get_ylim())
    return [t.label1.get_text() for t in (*ax.yaxis.get_major_ticks(), *ax.yaxis.get_minor_ticks())
            if t.label1.get_visible() and t.label1.get_text() and lo <= t.get_loc() <= hi]


@pytest.mark.parametrize("values", [
    [-30.0, -12.0, -2.0],          # negative only, within two decades (an actor loss)
    [1.2, 1.5, 1.8],               # positive, within one decade
    [-0.5, 0.1, 0.3],              # either side of zero, small (a temperature loss)
    [0.02, 3.0, 40.0],             # positive, three decades
    [-400.0, -1.0, 2.0],           # either side of zero, large
])
def test_every_training_panel_has_readable_y_ticks(tmp_path, drawn, values):
    from softac.config import to_dict
    from softac.plot import plot_training

    run = tmp_path / "run"
    _eval_run(run, to_dict(load_config("pendulum")), [{"step": 1000, "return_mean": -1.0, "time": 1}])
    (run / "train.csv").write_text("step,episode_return,episode_length,loss_actor\n" + "".join(
        f"{1000 * (i + 1)},-100,200,{v}\n" for i, v in enumerate(values)))
    plot_training({"sac": [run]}, tmp_path / "t.png")
    (ax,) = [a for a in drawn[-1].axes if a.get_title() == "loss_actor"]
    labels = _tick_labels(ax)
    assert len(labels) >= 2 and all(len(t) <= 8 and "times" not in t for t in labels), labels


def test_the_report_lists_only_the_settings_a_runs_learner_has(tmp_path):
    from softac.config import save_yaml
    from softac.report import make_report

    sweep = tmp_path / "sweep"
    for trial, algo in (("0000", "sac"), ("0001", "td3")):
        run = sweep / "trials" / trial / "seed0"
        run.mkdir(parents=True)
        save_yaml(load_config("pendulum", [f"algo={algo}"]), run / "config.yaml")
        (run / "eval.csv").write_text("step,return_mean,return_std,length_mean,time\n200,-500.0,1.0,200,1\n")
    (sweep / "sweep.md").write_text("# Sweep\n\n`softac sweep x.yaml --jobs 2`\n\n| trial |\n|---|\n| 0000 |\n")
    (sweep / "sweep.csv").write_text("trial\n0000\n")
    page = make_report(sweep)["md"].read_text()
    td3 = next(line for line in page.splitlines() if line.startswith("| trials/0001"))
    assert "`algo.name=td3`" in td3 and "`algo.policy_delay=2`" in td3
    assert "unset" not in td3 and "lr_alpha" not in td3  # SAC's keys are no TD3 setting


def test_compare_quotes_the_command_as_typed(tmp_path, monkeypatch):
    import softac.compare as compare_module

    seen = {}

    def fake_compare(*args, command=None, **kwargs):
        seen["command"] = command
        md = tmp_path / "comparison.md"
        md.write_text("table\n")
        return {"md": md}, []

    monkeypatch.setattr(compare_module, "compare", fake_compare)
    assert main(["compare", "report001-bipedal", "--jobs", "2", "run.total_steps=5000", "--seeds", "0", "1"]) == 0
    assert seen["command"] == "softac compare report001-bipedal --jobs 2 run.total_steps=5000 --seeds 0 1"
    exp = compare_module.load_experiment("report001-bipedal", ["run.total_steps=5000"], str(tmp_path), [0])
    exp.command = seen["command"]
    assert f"`{seen['command']}` (ran seeds [0]" in compare_module._markdown(exp, [])


def test_learn_puts_the_agents_runs_under_a_root_and_says_what_replaces_sb3_callbacks(tmp_path):
    agent = softac.SAC("Pendulum-v1", tensorboard_log=str(tmp_path / "root"), **TINY)
    agent.learn(60)
    assert agent.run_dir.parent == tmp_path / "root" and (agent.run_dir / "tb").is_dir()

    class EvalCallback:  # SB3's, by its shape: BaseCallback.init_callback
        def init_callback(self, model):
            pass

    for cb, words in [(EvalCallback(), "EvalCallback is an SB3 callback, which softac's loop does not call; "
                                       "instead: every run evaluates every run.eval_every"),
                      (lambda _locals, _globals: True, "is not a softac.Callback; subclass softac.Callback")]:
        with pytest.raises(ConfigError) as e:
            agent.learn(10, callback=cb)
        assert words in str(e.value) and "\n" not in str(e.value)
    assert agent.num_timesteps == 60
    agent.close()


def test_a_runs_report_shows_the_commands_typed(tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", "pendulum", "run.total_steps=60", "algo.learning_starts=30", "algo.hidden_sizes=[16,16]",
            "algo.batch_size=16", "run.eval_episodes=1", "run.progress=false", "algo.compile=off"]
    assert main([*args, "--run-dir", str(run)]) == 0
    assert main(["train", "--resume", str(run), "run.total_steps=90"]) == 0
    typed = [f"softac {shlex.join(args)} --run-dir {run}", f"softac train --resume {run} run.total_steps=90"]
    assert "'algo.hidden_sizes=[16,16]'" in typed[0]  # as a shell takes it again
    assert (run / "commands.txt").read_text().splitlines() == typed
    assert main([*args, "--run-dir", str(run)]) == 2  # refused (exists): recorded nowhere
    assert (run / "commands.txt").read_text().splitlines() == typed
    assert main(["report", str(run)]) == 0
    md = (run / "report.md").read_text()
    made = md.split("How it was made", 1)[1]
    assert made.index(typed[0]) < made.index(typed[1]) < made.index(f"softac train {run}/config.yaml")
