"""Tasks declare, generic code loops: typed task options (and the older keys they replace), episode metrics."""

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

from softac import config as C
from softac.cli import main
from softac.config import ConfigError, EnvConfig, RacingConfig, from_dict, load_config, to_dict
from softac.envs import make_env
from softac.envs.spec import EpisodeMetric
from softac.envs.tasks import FAMILIES
from softac.train.evaluate import evaluate, format_eval
from softac.train.loop import config_diff, load_run_config

# An env section as softac wrote it into every run's config.yaml (and checkpoint) before the typed sections.
LEGACY_RACING_ENV = {"id": "softac/Racing-v0", "max_episode_steps": None, "n_envs": 1, "step_beside_update": False,
                     "refined_reward": False, "terrain": "random", "terrain_seed": 0,
                     "kwargs": {"size": 40, "frame_stack": 3, "action_repeat": 2}}


def _yaml(path, data):
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_every_task_section_has_its_family():
    assert [f.section for f in FAMILIES] == list(C.TASK_OPTIONS)
    assert all(isinstance(getattr(EnvConfig(), s), cls) for s, cls in C.TASK_OPTIONS.items())


def test_older_keys_in_a_yaml_file_move_into_their_sections(tmp_path):
    walker = load_config(str(_yaml(tmp_path / "w.yaml", {"env": {
        "id": "BipedalWalkerHardcore-v3", "refined_reward": True, "terrain": "fixed", "terrain_seed": 2}})))
    assert walker.env.bipedal == C.BipedalConfig(refined_reward=True, terrain="fixed", terrain_seed=2)
    racing = load_config(str(_yaml(tmp_path / "r.yaml", {"env": {
        "id": "softac/Racing-v0", "kwargs": {"size": 32, "features": "vit", "vit_arch": "tiny"}}})))
    assert (racing.env.racing.size, racing.env.racing.features, racing.env.racing.vit_arch) == (32, "vit", "tiny")
    assert racing.env.kwargs == {}
    # A generic env's kwargs stay gymnasium.make's.
    plain = load_config(str(_yaml(tmp_path / "p.yaml", {"env": {"id": "BipedalWalker-v3",
                                                                "kwargs": {"hardcore": True}}})))
    assert plain.env.kwargs == {"hardcore": True} and plain.env.racing == RacingConfig()


def test_an_older_file_extending_a_preset_overrides_its_new_keys(tmp_path):
    # bipedal-walker sets env.bipedal.refined_reward: true; the older key in the file extending it wins, as it did.
    cfg = load_config(str(_yaml(tmp_path / "a.yaml", {"extends": "bipedal-walker", "env": {"refined_reward": False}})))
    assert cfg.env.bipedal.refined_reward is False
    # The racing env's kwargs replaced the preset's kwargs as a whole: the options they leave out take their defaults.
    cfg = load_config(str(_yaml(tmp_path / "b.yaml", {"extends": "racing-asymmetric",
                                                      "env": {"kwargs": {"size": 48}}})))
    assert (cfg.env.racing.size, cfg.env.racing.frame_stack, cfg.env.racing.action_repeat) == (48, 4, 1)
    assert load_config("racing-asymmetric").env.racing.action_repeat == 2


def test_older_keys_as_overrides():
    cfg = load_config("racing-dino-asymmetric", ["env.kwargs.size=40", "env.kwargs.vit_arch=tiny"])
    assert (cfg.env.racing.size, cfg.env.racing.vit_arch, cfg.env.racing.features) == (40, "tiny", "vit")
    cfg = load_config("report003-hardcore-fixed-seed2", ["env.terrain_seed=5", "env.refined_reward=false"])
    assert cfg.env.bipedal == C.BipedalConfig(refined_reward=False, terrain="fixed", terrain_seed=5)
    # The env id the overrides end with decides whether env.kwargs are the racing env's options.
    cfg = C.replace(C.Config(), **{"env.id": "softac/Racing-v0", "env.kwargs": {"max_frames": 30}})
    assert cfg.env.racing.max_frames == 30 and cfg.env.kwargs == {}


def test_a_saved_run_config_and_checkpoint_config_of_an_older_version_load_and_resume_unchanged(tmp_path):
    legacy = {"env": LEGACY_RACING_ENV, "algo": {"name": "sac"}, "run": {"seed": 3}}
    run = tmp_path / "run"
    run.mkdir()
    _yaml(run / "config.yaml", legacy)
    cfg = load_run_config(run)
    assert (cfg.env.racing.size, cfg.env.racing.frame_stack, cfg.env.racing.action_repeat) == (40, 3, 2)
    assert cfg.env.bipedal == C.BipedalConfig() and cfg.env.kwargs == {}
    # A resume compares the checkpoint's config (older keys) with the run's: the same settings, no difference.
    assert config_diff(to_dict(from_dict(legacy)), to_dict(cfg)) == []
    # `softac train <saved config.yaml> key=value` takes older and newer keys alike.
    assert load_config(str(run / "config.yaml"), ["env.kwargs.size=16"]).env.racing.size == 16
    assert load_config(str(run / "config.yaml"), ["env.racing.size=24"]).env.racing.size == 24


@pytest.mark.parametrize("env,needle", [
    ({"id": "BipedalWalker-v3", "refined_reward": True, "bipedal": {"refined_reward": False}},
     "env.refined_reward is the older name of env.bipedal.refined_reward, and the config sets both, to True and False"),
    ({**LEGACY_RACING_ENV, "racing": {"size": 64}},
     "env.kwargs.size is the older name of env.racing.size, and the config sets both, to 40 and 64"),
])
def test_an_older_key_and_its_new_one_disagreeing_is_an_error(tmp_path, env, needle):
    with pytest.raises(ConfigError) as e:
        load_config(str(_yaml(tmp_path / "c.yaml", {"env": env})))
    assert needle in str(e.value) and "\n" not in str(e.value)
    # The same value under both names is one setting.
    same = {**env, "bipedal": {"refined_reward": True}} if "bipedal" in env else {**env, "racing": {"size": 40}}
    load_config(str(_yaml(tmp_path / "d.yaml", {"env": same})))


@pytest.mark.parametrize("override,needle", [
    ("env.racing.sise=40", "unknown key 'env.racing.sise': did you mean 'size'?"),
    ("env.kwargs.sise=40", "unknown key 'env.racing.sise': did you mean 'size'?"),
    ("env.racing.size=4", "env.racing.size: 4 is out of range; valid: [8, inf)"),
    ("env.racing.rules=f1", "env.racing.rules: 'f1' is not valid; expected one of 'softac', 'carracing'"),
    ("env.racing.vit_dtype=fp16", "env.racing.vit_dtype: 'fp16' is not valid; expected one of 'auto', 'bf16', 'fp32'"),
    ("env.bipedal.terrain=flat", "env.bipedal.terrain: 'flat' is not valid; expected one of 'random', 'fixed'"),
])
def test_a_typed_option_typo_is_one_line(override, needle):
    with pytest.raises(ConfigError) as e:
        load_config("racing-asymmetric", [override])
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_a_typed_option_typo_through_the_cli(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(["train", "racing-asymmetric", "env.racing.frame_stak=2"])
    err = capsys.readouterr().err.strip()
    assert code != 0 and err == ("error: unknown key 'env.racing.frame_stak': did you mean 'frame_stack'? valid keys "
                                 "here: " + ", ".join(sorted(f.name for f in C.dataclasses.fields(RacingConfig))))
    assert not list(tmp_path.iterdir())  # refused before a run directory was made


@pytest.mark.parametrize("preset,override,needle", [
    ("pendulum", "env.racing.size=32", "env.racing applies to softac/Racing-v0 only, not Pendulum-v1"),
    ("pendulum", "env.refined_reward=true", "env.bipedal applies to BipedalWalker only, not Pendulum-v1"),
    ("racing-asymmetric", "env.bipedal.terrain=fixed", "env.bipedal applies to BipedalWalker only, not softac/Racing"),
    ("bipedal-walker", "env.parking.walls=false", "env.parking applies to highway-env's parking-v0 only, not Bipedal"),
    ("racing-trackmania", "env.racing.size=32", "env.racing applies to softac/Racing-v0 only, not softac/Trackmania"),
])
def test_a_section_set_for_another_env_is_one_line(preset, override, needle):
    cfg = load_config(preset, [override])
    with pytest.raises(ConfigError) as e:
        make_env(cfg.env)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_a_racing_env_made_from_its_typed_options():
    env = make_env(EnvConfig(id="softac/Racing-v0", racing=RacingConfig(size=24, frame_stack=2, max_frames=20)))
    try:
        obs, _ = env.reset(seed=0)
        assert obs["image"].shape == (2, 24, 24) and env.unwrapped.max_frames == 20
    finally:
        env.close()
    with pytest.raises(ConfigError, match="takes its options as env.racing"):
        make_env(EnvConfig(id="softac/Racing-v0", kwargs={"size": 24}))  # built in Python, bypassing the loader


# --------------------------------------------------------------------------- declared episode metrics
COINS = EpisodeMetric("coins", "coins_mean", "coins collected")
LUCKY = EpisodeMetric("lucky", "lucky_rate", "lucky", percent=True)


class CoinsEnv(gym.Env):
    """Three steps an episode; the last step's info holds coins = 2 x seed, lucky = odd seed, and the success and
    crash flags softac's own tasks report, which this task does not declare."""

    episode_metrics = (COINS, LUCKY)

    def __init__(self):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.seed_, self.t = seed, 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        info = {"coins": 2.0 * self.seed_, "lucky": self.seed_ % 2 == 1, "is_success": True, "crashed": True} \
            if self.t == 3 else {"coins": 100.0}  # only the episode's last step counts
        return np.zeros(1, np.float32), 1.0, self.t == 3, False, info


if "softac-test/Coins-v0" not in gym.registry:
    gym.register("softac-test/Coins-v0", entry_point=CoinsEnv, disable_env_checker=True)


class Still:
    def act(self, obs, deterministic=True):
        return torch.zeros(1, 1)


def test_evaluate_reports_exactly_the_metrics_the_env_declares():
    res = evaluate(Still(), EnvConfig(id="softac-test/Coins-v0"), episodes=4, seed=5)
    # Seeds 5..8: coins 10, 12, 14, 16; lucky 1, 0, 1, 0.
    assert res["coins_mean"] == 13.0 and res["lucky_rate"] == 0.5
    assert "success_rate" not in res and "crash_rate" not in res
    assert res["metrics"] == (COINS, LUCKY)
    assert format_eval(res).endswith("mean length 3, coins collected 13.0, lucky rate 50%")
    # Told which metrics to average, evaluate averages those.
    res = evaluate(Still(), EnvConfig(id="softac-test/Coins-v0"), episodes=2, seed=0, metrics=(LUCKY,))
    assert res["lucky_rate"] == 0.5 and "coins_mean" not in res


def test_compare_shows_the_metrics_a_run_declares(tmp_path):
    from softac.compare import load_experiment, write_report

    path = _yaml(tmp_path / "exp.yaml", {"compare": {"seeds": [0, 1], "out_dir": str(tmp_path / "runs"),
                                                     "learners": {"sac": {"preset": "pendulum"}}}})
    exp = load_experiment(str(path))
    for job in exp.jobs:
        job.run_dir.mkdir(parents=True)
        s = job.seed
        with open(job.run_dir / "eval.csv", "w", newline="") as f:
            w = csv.DictWriter(f, ["step", "return_mean", "length_mean", "time", "laps_done", "lucky_rate"])
            w.writeheader()
            w.writerow({"step": 100, "return_mean": -5.0, "length_mean": 10.0, "time": 1.0, "laps_done": 1 + 2 * s,
                        "lucky_rate": 0.5 * s})
        metrics = [{"info_key": "laps", "name": "laps_done", "label": "laps (of 3)", "percent": False},
                   {"info_key": "lucky", "name": "lucky_rate", "label": "lucky", "percent": True}]
        _yaml(job.run_dir / "env_spec.yaml", {"id": "Pendulum-v1", "metrics": metrics})
    out = write_report(exp)
    md = out["md"].read_text()
    assert "| lucky (final eval) | episode length (final eval) | laps (final eval, of 3) |" in md
    assert "| 25 % | 10.0 | 2.0 |" in md  # means over the two seeds: lucky 0 and 50 %, laps 1 and 3
    row = next(csv.DictReader(open(out["csv"])))
    assert float(row["final_laps_done"]) == 2.0 and float(row["final_lucky_rate"]) == 0.25
