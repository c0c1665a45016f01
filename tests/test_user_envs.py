"""The user's own envs through every command: ``module:Env-vN`` ids, ``env.imports``, ``--import``,
and ``train(cfg, env=...)`` with a factory or an instance."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from softac.cli import main
from softac.config import ConfigError, load_config
from softac.train import train

MODULE = "softac_user_point_env"
ENV_ID = "UserPoint-v0"
TINY = ["run.total_steps=240", "algo.learning_starts=60", "run.eval_every=240", "run.eval_episodes=1",
        "run.checkpoint_every=240", "algo.hidden_sizes=[16,16]", "algo.compile=off", "run.progress=false"]

SOURCE = textwrap.dedent(f'''
    import gymnasium as gym
    import numpy as np


    class UserPoint(gym.Env):
        """A point on a line driven toward 0; actions in [-3, 3] (not softac's [-1, 1]), 30-step episodes."""

        metadata = {{"render_modes": ["rgb_array"], "render_fps": 10}}

        def __init__(self, render_mode=None):
            self.observation_space = gym.spaces.Box(-10.0, 10.0, (2,), np.float32)
            self.action_space = gym.spaces.Box(-3.0, 3.0, (1,), np.float32)
            self.render_mode = render_mode

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.x, self.t = float(self.np_random.uniform(-5, 5)), 0
            return self._obs(), {{}}

        def _obs(self):
            return np.array([self.x, self.t / 30], np.float32)

        def step(self, action):
            self.x = float(np.clip(self.x + 0.1 * float(action[0]), -10, 10))
            self.t += 1
            return self._obs(), -abs(self.x), False, self.t >= 30, {{}}

        def render(self):
            frame = np.zeros((16, 16, 3), np.uint8)
            frame[:, int(np.clip((self.x + 10) / 20 * 15, 0, 15))] = 255
            return frame


    class TenfoldReward(gym.RewardWrapper):
        def reward(self, reward):
            return 10.0 * reward


    gym.register(id="{ENV_ID}", entry_point=f"{{__name__}}:UserPoint")
''')


@pytest.fixture
def project(tmp_path, monkeypatch):
    """A user's project folder holding their env module; the working directory, not on sys.path."""
    (tmp_path / f"{MODULE}.py").write_text(SOURCE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    sys.modules.pop(MODULE, None)
    yield tmp_path
    sys.modules.pop(MODULE, None)
    gym.registry.pop(ENV_ID, None)


def fresh_softac(args, cwd) -> subprocess.CompletedProcess:
    """The CLI in a new interpreter that has never seen the env registered (-P: no cwd on sys.path, as the
    ``softac`` console script)."""
    code = "import sys; from softac.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-P", "-c", code, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def test_a_module_colon_id_trains_and_every_command_of_a_fresh_process_sees_the_env(project, capsys):
    assert main(["train", "pendulum", f"env.id={MODULE}:{ENV_ID}", f"env.wrappers=[{MODULE}:TenfoldReward]", *TINY,
                 "--run-dir", "r"]) == 0
    assert (project / "r" / "checkpoint.pt").exists()
    # The policy acts in [-1, 1]; the spec keeps the env's own bounds for deployment.
    import yaml

    spec = yaml.safe_load((project / "r" / "env_spec.yaml").read_text())
    assert spec["action_low"] == [-3.0] and spec["action_high"] == [3.0]
    out = fresh_softac(["eval", "r", "--episodes", "2"], project)
    assert out.returncode == 0, out.stderr
    assert f"{MODULE}:{ENV_ID}" in out.stdout and "over 2 episodes" in out.stdout
    out = fresh_softac(["video", "r", "--out", "v.gif", "--fps", "10"], project)
    assert out.returncode == 0, out.stderr
    assert (project / "v.gif").stat().st_size > 0


def test_env_imports_reach_compares_subprocesses_and_import_flag_reaches_eval(project, capsys):
    overrides = "\n".join(f"    {o.split('=')[0]}: {o.split('=', 1)[1]}" for o in TINY)
    (project / "exp.yaml").write_text(f"""description: two seeds of SAC on the user's env
compare:
  seeds: [0, 1]
  out_dir: cmp
  overrides:
    env.id: {ENV_ID}
    env.imports: [{MODULE}]
{overrides}
  learners:
    sac: {{preset: pendulum}}
""")
    assert main(["compare", "exp.yaml", "--jobs", "2"]) == 0, capsys.readouterr().err
    runs = sorted((project / "cmp").rglob("checkpoint.pt"))
    assert len(runs) == 2
    assert "sac" in (project / "cmp" / "comparison.md").read_text()
    # A run whose config does not name the module: `--import` names it for the command.
    assert main(["train", "pendulum", f"env.id={ENV_ID}", f"--import={MODULE}", *TINY, "--run-dir", "q"]) == 0
    cfg = yaml_config(project / "q")
    assert cfg["env"]["imports"] == [MODULE]


def yaml_config(run: Path) -> dict:
    import yaml

    return yaml.safe_load((run / "config.yaml").read_text())


def test_an_unregistered_module_or_id_is_one_line(project, capsys):
    assert main(["train", "pendulum", "env.id=no_such_module_zz:Foo-v0", *TINY, "--run-dir", "x"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: env.id: no module 'no_such_module_zz'") and "\n" not in err
    assert main(["train", "pendulum", f"env.id={MODULE}:Nope-v0", *TINY, "--run-dir", "x"]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown env 'Nope-v0'" in err and "\n" not in err
    assert not (project / "x").exists()


def test_train_takes_a_factory_or_an_instance_of_an_unregistered_env(project, capsys):
    sys.path.append(str(project))
    import importlib

    mod = importlib.import_module(MODULE)
    gym.registry.pop(ENV_ID, None)  # a class the user never registered
    cfg = load_config("pendulum", TINY)
    made = []

    def factory(render_mode=None):
        made.append(render_mode)
        return mod.UserPoint(render_mode)

    res = train(cfg, run_dir=project / "f", env=factory)
    assert res.steps == 240 and np.isfinite(res.final_eval["return_mean"])
    # The probe, the training env, the two evaluations (at 240 and the final one): each a new env.
    assert len(made) >= 4
    assert yaml_config(project / "f")["env"]["id"] == "UserPoint"
    res = train(cfg, run_dir=project / "i", env=mod.UserPoint())
    assert res.steps == 240
    with pytest.raises(ConfigError, match="gymnasium.Env or a function"):
        train(cfg, run_dir=project / "bad", env=42)
    # The CLI cannot make an env it was never told how to: one line saying what to do.
    assert main(["eval", str(project / "f"), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown env 'UserPoint'" in err and "env.imports" in err and "\n" not in err


def test_the_users_wrappers_go_around_the_task_and_a_bad_one_is_one_line(project):
    from softac.config import EnvConfig
    from softac.envs import make_env

    plain = make_env(EnvConfig(id=f"{MODULE}:{ENV_ID}"))
    wrapped = make_env(EnvConfig(id=f"{MODULE}:{ENV_ID}", wrappers=(f"{MODULE}:TenfoldReward",)))
    plain.reset(seed=3)
    wrapped.reset(seed=3)
    action = np.array([0.5], np.float32)
    assert wrapped.step(action)[1] == pytest.approx(10 * plain.step(action)[1])
    for bad, why in [(f"{MODULE}:Nope", "has no 'Nope'"), ("TenfoldReward", "not 'module:Name'"),
                     ("no_such_mod_zz:W", "no module 'no_such_mod_zz'")]:
        with pytest.raises(ConfigError, match=why):
            make_env(EnvConfig(id=f"{MODULE}:{ENV_ID}", wrappers=(bad,)))
