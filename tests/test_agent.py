"""The agent object (softac.SAC(env).learn / predict / save / load, evaluate_policy, callbacks) over the same loop."""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import softac
from softac.cli import main
from softac.config import ConfigError, load_config
from softac.log import read_csv
from softac.train.checkpoint import CheckpointError, load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
# Pendulum episodes are 200 steps; 32x32 nets, updates from step 100, eager (a compile would dwarf these runs).
TINY = dict(learning_starts=100, hidden_sizes=(32, 32), batch_size=32, compile="off",
            run={"eval_every": 200, "eval_episodes": 1, "checkpoint_every": 300, "log_every": 100},
            buffer={"capacity": 10_000})


class Recorder(softac.Callback):
    """Every event with the step it came at."""

    def __init__(self):
        self.events: list[tuple] = []

    def on_training_start(self, trainer):
        self.events.append(("start", trainer.step))

    def on_step(self, trainer):
        self.events.append(("step", trainer.step))

    def on_episode_end(self, trainer, episode):
        self.events.append(("episode", trainer.step, episode.ret, episode.length))

    def on_eval(self, trainer, results):
        self.events.append(("eval", trainer.step, results["return_mean"]))

    def on_checkpoint(self, trainer, path):
        self.events.append(("checkpoint", trainer.step, Path(path)))

    def on_training_end(self, trainer):
        self.events.append(("end", trainer.step))

    def of(self, kind: str) -> list[tuple]:
        return [e[1:] for e in self.events if e[0] == kind]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A SAC agent trained 600 steps on Pendulum (3 episodes, evals at 200/400/600, checkpoints at 300/600)."""
    tmp = tmp_path_factory.mktemp("trained")
    rec = Recorder()
    agent = softac.SAC("Pendulum-v1", run_dir=tmp / "run", **TINY).learn(600, callbacks=[rec])
    yield agent, rec, tmp
    agent.close()


def pendulum_obs(n: int, seed: int = 0) -> np.ndarray:
    """n observations Pendulum can give: [cos th, sin th, th_dot]."""
    rng = np.random.default_rng(seed)
    th, th_dot = rng.uniform(-np.pi, np.pi, n), rng.uniform(-8, 8, n)
    return np.stack([np.cos(th), np.sin(th), th_dot], 1).astype(np.float32)


# --------------------------------------------------------------------------- settings
def test_settings_are_the_configs_keys(tmp_path):
    agent = softac.TD3(preset="pendulum-td3", learning_starts=100, run={"eval_every": 500},
                       **{"buffer.capacity": 5000}, env={"max_episode_steps": 150}, seed=3)
    want = load_config("pendulum-td3", ["algo.learning_starts=100", "run.eval_every=500", "buffer.capacity=5000",
                                        "env.max_episode_steps=150", "run.seed=3", "run.progress=false"])
    assert agent.config == want
    ddpg = softac.DDPG("Pendulum-v1").config.algo
    assert (ddpg.name, ddpg.n_critics, ddpg.policy_delay, ddpg.target_noise) == ("td3", 1, 1, 0.0)
    # A SAC preset given to another learner keeps the settings both have, as `algo=td3` does on the command line.
    assert softac.TD3(preset="pendulum").config == load_config("pendulum", ["algo=td3", "run.progress=false"])


@pytest.mark.parametrize("make, words", [
    (lambda: softac.SAC("CnnPolicy", "Pendulum-v1"), "give 'MlpPolicy' or no policy name"),
    (lambda: softac.SAC("Pendulum-v1", batch_sise=64), "did you mean 'batch_size'"),
    (lambda: softac.SAC("Pendulum-v1", eval_every=500), "run={'eval_every': ...}"),
    (lambda: softac.SAC("Pendulum-v1", tau=3), "algo.tau: 3.0 is out of range"),
    (lambda: softac.SAC("Pendulm-v1"), "did you mean Pendulum-v1"),
    (lambda: softac.SAC("Pendulum-v1", algo={"name": "td3"}), "softac.TD3"),
    (lambda: softac.SAC(), "no env"),
])
def test_bad_settings_are_one_line_errors_and_make_no_run(tmp_path, monkeypatch, make, words):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as e:
        make()
    assert words in str(e.value) and "\n" not in str(e.value)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- learn and callbacks
def test_callback_events_are_what_the_run_produced(trained):
    agent, rec, _ = trained
    assert agent.num_timesteps == 600 and agent.results.steps == 600 and not agent.results.stopped_by_callback
    assert rec.events[0] == ("start", 0) and rec.events[-1] == ("end", 600)
    assert rec.of("step") == [(s,) for s in range(1, 601)]
    episodes = rec.of("episode")
    assert [e[2] for e in episodes] == [200, 200, 200]
    logged = read_csv(agent.run_dir / "episodes.csv")
    assert [e[1] for e in episodes] == pytest.approx([r["return"] for r in logged])
    assert [e[0] for e in rec.of("eval")] == [200, 400, 600]
    assert rec.of("eval") == agent.results.evals
    assert rec.of("checkpoint") == [(300, agent.run_dir / "checkpoint.pt"), (600, agent.run_dir / "checkpoint.pt")]
    assert load_checkpoint(agent.run_dir)["step"] == 600


def test_two_learn_calls_are_one_run(tmp_path):
    agent = softac.SAC("Pendulum-v1", run_dir=tmp_path / "run", **TINY)
    agent.learn(150)
    first = agent.run_dir
    agent.learn(total_timesteps=150)  # SB3's keyword
    assert agent.num_timesteps == 300 and agent.run_dir == first == tmp_path / "run"
    assert load_config(str(first / "config.yaml")).run.total_steps == agent.config.run.total_steps == 300
    assert load_checkpoint(first)["step"] == 300
    assert [r["step"] for r in read_csv(first / "eval.csv")] == [150, 200, 300]  # each call ends with an eval
    assert [r["step"] for r in read_csv(first / "episodes.csv")] == [200]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    agent.close()


def test_a_callback_returning_false_stops_and_checkpoints_the_run(tmp_path):
    class StopAt(softac.Callback):
        def on_step(self, trainer):
            return trainer.step != 250

    rec = Recorder()
    agent = softac.SAC("Pendulum-v1", run_dir=tmp_path / "run", **TINY).learn(600, callbacks=[StopAt(), rec])
    assert agent.num_timesteps == 250 and agent.results.stopped_by_callback
    assert rec.of("checkpoint")[-1] == (250, agent.run_dir / "checkpoint.pt")
    assert load_checkpoint(agent.run_dir)["step"] == 250
    assert rec.events[-1] == ("end", 250)
    agent.learn(50)  # goes on from the stop
    assert agent.num_timesteps == 300 and not agent.results.stopped_by_callback
    agent.close()


def test_stop_on_reward_threshold_stops_at_the_first_evaluation_reaching_it(trained, tmp_path):
    _, rec, _ = trained
    evals = rec.of("eval")  # [(200, r), (400, r), (600, r)] of the same settings and seed
    threshold = max(r for _, r in evals[:-1])
    stop_step = next(s for s, r in evals if r >= threshold)
    seen = Recorder()
    agent = softac.SAC("Pendulum-v1", run_dir=tmp_path / "run", **TINY)
    agent.learn(600, callbacks=[softac.StopTrainingOnRewardThreshold(threshold), seen])
    assert seen.of("eval") == [e for e in evals if e[0] <= stop_step]  # the same run up to the stop
    assert agent.num_timesteps == stop_step < 600 and agent.results.stopped_by_callback
    with pytest.raises(ConfigError, match="has no 'succes_rate'; valid: .*return_mean"):
        agent.learn(200, callbacks=softac.StopTrainingOnRewardThreshold(0.9, metric="succes_rate"))
    agent.close()


# --------------------------------------------------------------------------- predict
def test_predict_maps_the_actor_onto_the_envs_bounds(trained):
    agent, _, _ = trained
    obs = pendulum_obs(64)
    with torch.inference_mode():
        mean = agent.learner.actor.act({"obs": torch.as_tensor(obs)}, True).numpy()  # [-1, 1]
    # Pendulum's torque is in [-2, 2]: T(x) = -2 + (x + 1) * 4 / 2 = 2x.
    batch, state = agent.predict(obs, deterministic=True)
    assert state is None and batch.shape == (64, 1) and batch.dtype == np.float32
    np.testing.assert_allclose(batch, 2 * mean, rtol=1e-6, atol=1e-6)
    single, _ = agent.predict(obs[5], deterministic=True)
    assert single.shape == (1,)
    np.testing.assert_allclose(single, batch[5], rtol=1e-6, atol=1e-6)
    sampled, _ = agent.predict(np.repeat(obs[:1], 500, 0))
    assert np.all(np.abs(sampled) <= 2.0) and np.abs(sampled).max() > 1.0  # samples, in the env's bounds
    assert np.std(sampled) > 0.05
    as_dict, _ = agent.predict({"obs": obs.astype(np.float64)}, deterministic=True)  # the leaf by name, any float
    np.testing.assert_allclose(as_dict, batch, rtol=1e-6, atol=1e-6)


def test_predict_refuses_a_wrong_shape_in_one_line(trained):
    agent, _, _ = trained
    for obs, words in [(np.zeros(4), "observation 'obs' has shape (4,); expected (3,) or (B, 3)"),
                       (np.zeros((2, 2, 3)), "has shape (2, 2, 3)"),
                       ({"state": np.zeros(3)}, "leaves ['obs'] missing")]:
        with pytest.raises(ValueError) as e:
            agent.predict(obs)
        assert words in str(e.value) and "\n" not in str(e.value)


class TwoLeaves(gym.Env):
    """Dict observations (a position and a target), two actions in [-3, 3], 20-step episodes."""

    def __init__(self, render_mode=None):
        box = gym.spaces.Box(-5.0, 5.0, (2,), np.float32)
        self.observation_space = gym.spaces.Dict({"pos": box, "target": box})
        self.action_space = gym.spaces.Box(-3.0, 3.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.target = self.np_random.uniform(-4, 4, (2, 2)).astype(np.float32)
        self.t = 0
        return self._obs(), {}

    def _obs(self):
        return {"pos": self.pos.copy(), "target": self.target.copy()}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.1 * np.asarray(action, np.float32), -5, 5)
        self.t += 1
        return self._obs(), -float(np.abs(self.pos - self.target).sum()), False, self.t >= 20, {}


def test_predict_on_dict_observations(tmp_path):
    agent = softac.SAC(TwoLeaves, run_dir=tmp_path / "run", hidden_sizes=(16, 16))
    obs = {"pos": np.array([[1, 2], [-1, 0], [3, 3]], np.float32), "target": np.zeros((3, 2), np.float32)}
    actions, _ = agent.predict(obs, deterministic=True)
    with torch.inference_mode():
        mean = agent.learner.actor.act({k: torch.as_tensor(v) for k, v in obs.items()}, True).numpy()
    np.testing.assert_allclose(actions, 3 * mean, rtol=1e-6, atol=1e-6)  # [-3, 3]: T(x) = 3x
    one, _ = agent.predict({k: v[1] for k, v in obs.items()}, deterministic=True)
    np.testing.assert_allclose(one, actions[1], rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match=r"leaves \['target'\] missing; expected pos, target"):
        agent.predict({"pos": obs["pos"]})
    with pytest.raises(ValueError, match="dict observations .*pass a dict"):
        agent.predict(obs["pos"])
    with pytest.raises(ValueError, match="disagree on one observation or a batch"):
        agent.predict({"pos": obs["pos"], "target": obs["target"][0]})
    agent.close()


# --------------------------------------------------------------------------- save and load
def test_save_and_load_round_trip(trained, tmp_path):
    agent, _, _ = trained
    path = agent.save(tmp_path / "pendulum-sac")
    assert path == tmp_path / "pendulum-sac.pt" and sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    state = torch.load(path, weights_only=True)  # plain data: nothing to unpickle
    assert state["step"] == 600 and state["buffer"] is None and state["config"]["algo"]["name"] == "sac"
    assert state["env_spec"]["action_high"].tolist() == [2.0]
    for loaded in (softac.load(tmp_path / "pendulum-sac"), softac.SAC.load(path)):
        assert type(loaded) is softac.SAC and loaded.num_timesteps == 600 and loaded.run_dir is None
        obs = pendulum_obs(32)
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0],
                                      agent.predict(obs, deterministic=True)[0])
    with pytest.raises(ConfigError, match="holds a SAC agent.*softac.SAC.load"):
        softac.TD3.load(path)
    assert agent.save(path) == path  # its own kind of file is replaced


def test_save_never_overwrites_another_file_and_load_refuses_one(trained, tmp_path):
    agent, _, _ = trained
    notes = tmp_path / "notes.pt"
    notes.write_text("my notes")
    with pytest.raises(ConfigError, match="exists and is not a softac agent or checkpoint; not overwritten"):
        agent.save(notes)
    assert notes.read_text() == "my notes"
    with pytest.raises(CheckpointError) as e:
        softac.load(notes)
    assert "not a softac checkpoint" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        softac.load(tmp_path / "missing.pt")


def test_a_loaded_agent_refills_its_replay_then_trains_on_in_a_new_run(trained, tmp_path):
    agent, _, _ = trained
    loaded = softac.load(agent.save(tmp_path / "agent.pt"), run_dir=tmp_path / "more")
    before = {k: v.clone() for k, v in loaded.learner.actor.state_dict().items()}
    # No replay in the file: the first learning_starts (100) steps of the current policy refill it, no updates.
    loaded.learn(99)
    assert loaded.num_timesteps == 699 and loaded.run_dir == tmp_path / "more" != agent.run_dir
    after = loaded.learner.actor.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    loaded.learn(51)
    assert loaded.num_timesteps == 750 and load_checkpoint(tmp_path / "more")["step"] == 750
    assert not all(torch.equal(before[k], v) for k, v in loaded.learner.actor.state_dict().items())
    loaded.close()
    other = softac.load(tmp_path / "agent.pt", env="MountainCarContinuous-v0", run_dir=tmp_path / "other")
    with pytest.raises(ConfigError, match="env: MountainCarContinuous-v0 has observations .*made for Pendulum-v1"):
        other.learn(10)
    assert not (tmp_path / "other").exists()  # the refused run leaves nothing behind


def test_load_a_run_that_softac_train_wrote(tmp_path):
    run = tmp_path / "run"
    assert main(["train", "pendulum", "--run-dir", str(run), "run.total_steps=200", "algo.learning_starts=100",
                 "algo.hidden_sizes=[16,16]", "algo.batch_size=16", "algo.compile=off", "run.eval_episodes=1",
                 "run.progress=false"]) == 0
    for target in (run, run / "checkpoint.pt"):
        agent = softac.load(target)
        assert type(agent) is softac.SAC and agent.num_timesteps == 200
        assert agent.config == load_config(str(run / "config.yaml"))
        obs = pendulum_obs(8)
        with torch.inference_mode():
            mean = agent.learner.actor.act({"obs": torch.as_tensor(obs)}, True).numpy()
        np.testing.assert_allclose(agent.predict(obs, deterministic=True)[0], 2 * mean, rtol=1e-6, atol=1e-6)
        # The run's own final evaluation (seeded as evaluate_policy seeds it) comes back from the loaded weights.
        assert softac.evaluate_policy(agent, n_episodes=1)[0] == pytest.approx(
            float(re.match(r"return (-?[\d.]+)", (run / "final_eval.txt").read_text()).group(1)), abs=0.051)


# --------------------------------------------------------------------------- evaluate_policy
def test_evaluate_policy_on_an_id_an_instance_and_its_own_env(trained):
    agent, _, _ = trained
    returns, lengths = softac.evaluate_policy(agent, "Pendulum-v1", n_episodes=2, return_episode_rewards=True)
    assert lengths == [200, 200] and len(returns) == 2 and returns[0] != returns[1]
    mean, std = softac.evaluate_policy(agent, "Pendulum-v1", n_episodes=2)
    assert (mean, std) == pytest.approx((np.mean(returns), np.std(returns)))
    # An instance is the template of fresh envs seeded the same way: the same episodes.
    assert softac.evaluate_policy(agent, gym.make("Pendulum-v1"), n_episodes=2) == pytest.approx((mean, std))
    # On its own env, seeded as the run's evaluations: the run's final evaluation (1 episode).
    own, _ = softac.evaluate_policy(agent, n_episodes=1)
    assert own == pytest.approx(agent.results.final_eval["return_mean"])
    with pytest.raises(ConfigError, match="MountainCarContinuous-v0 has observations .*made for Pendulum-v1"):
        softac.evaluate_policy(agent, "MountainCarContinuous-v0", n_episodes=1)


# --------------------------------------------------------------------------- the other learners
@pytest.mark.parametrize("cls, settings, steps", [
    (softac.TD3, dict(learning_starts=100, hidden_sizes=(32, 32), batch_size=32, compile="off"), 300),
    (softac.DDPG, dict(learning_starts=100, hidden_sizes=(32, 32), batch_size=32, compile="off"), 300),
    (softac.PPO, dict(n_steps=64, batch_size=32, n_epochs=2, hidden_sizes=(16, 16), compile="off"), 256),
    (softac.SARSA, dict(bins=6, obs_low=(-1.0, -1.0, -8.0), obs_high=(1.0, 1.0, 8.0)), 200),
])
def test_other_learners_learn_and_predict(tmp_path, cls, settings, steps):
    agent = cls("Pendulum-v1", run_dir=tmp_path / "run", run={"eval_every": 10_000, "eval_episodes": 1}, **settings)
    agent.learn(steps)
    assert agent.num_timesteps == steps and load_checkpoint(agent.run_dir)["step"] == steps
    obs = pendulum_obs(16)
    norm_before = {k: v.clone() for k, v in agent.learner.actor.state_dict().items()}
    with torch.inference_mode():
        mean = agent.learner.actor.act({"obs": torch.as_tensor(obs)}, True).numpy()
    actions, _ = agent.predict(obs, deterministic=True)
    np.testing.assert_allclose(actions, 2 * mean, rtol=1e-6, atol=1e-6)
    sampled, _ = agent.predict(obs)
    assert sampled.shape == (16, 1) and np.all(np.abs(sampled) <= 2.0)
    # Acting is not training: PPO's observation statistics (and every other weight) stay as they were.
    assert all(torch.equal(norm_before[k], v) for k, v in agent.learner.actor.state_dict().items())
    loaded = softac.load(agent.save(tmp_path / "agent"))
    assert type(loaded) is cls
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)
    agent.close()


# --------------------------------------------------------------------------- the README's and the docs' examples
@pytest.mark.parametrize("page,heading", [("README.md", "## Python API"),
                                          ("docs/python-api.md", "## The agent object")])
def test_readme_python_api_example_runs(tmp_path, monkeypatch, page, heading):
    text = (ROOT / page).read_text()
    section = text.split(heading, 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, page, "exec"), {"__name__": "readme"})
    assert list((tmp_path / "runs").iterdir())


def test_save_refuses_a_nan_policy_and_writes_nothing(tmp_path):
    agent = softac.SAC("Pendulum-v1", run_dir=tmp_path / "run", **TINY)
    with torch.no_grad():
        next(agent.learner.actor.parameters()).fill_(float("nan"))
    with pytest.raises(ConfigError, match=r"holds NaN or inf \(first in actor\..*nothing written"):
        agent.save(tmp_path / "nan")
    assert not (tmp_path / "nan.pt").exists()
    agent.close()


def test_recurrent_predict_carries_state_and_restarts_at_episode_start(tmp_path):
    """SB3 RecurrentPPO's contract: the returned state goes back in; episode_start gives the first step's action."""
    env = gym.make("Pendulum-v1")
    agent = softac.SAC(env, run_dir=tmp_path / "run", **{"algo.memory": "lstm", "algo.memory_hidden": 8,
                                                         "algo.sequence_length": 4, "algo.batch_size": 2,
                                                         "algo.hidden_sizes": [16, 16], "run.progress": False})
    obs, _ = env.reset(seed=0)
    first, state = agent.predict(obs, deterministic=True)
    second, state = agent.predict(obs, state=state, deterministic=True)
    again, _ = agent.predict(obs, state=state, episode_start=[True], deterministic=True)
    assert state is not None and not np.allclose(first, second)  # the memory moved the same observation's action
    assert np.allclose(first, again)
    env.close()
