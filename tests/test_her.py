"""Hindsight relabelling on hand-built episodes, and SAC+HER learning a sparse goal task."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from softac.buffers import make_replay
from softac.buffers.her import HindsightReplayBuffer, goal_spec_of
from softac.envs.make import env_spec
from softac.config import ConfigError, load_config
from softac.envs import make_env
from softac.envs.parking import POINT_GOAL_ID, GoalSpec

torch.set_num_threads(1)

SENTINEL = -100.0  # the original desired goal: a relabelled row is one whose goal is not this
CRASH_PENALTY = -5.0


def _spec() -> GoalSpec:
    # reward = -|a - d|_1 ; success when the goal is reached exactly (within 0.5 of a step index)
    reward = lambda a, d: -(a - d).abs().sum(-1)
    return GoalSpec(reward, lambda a, d: (a - d).abs().sum(-1) < 0.5, terminate_on_success=True)


def _space() -> gym.spaces.Dict:
    box = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    return gym.spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})


def _buffer(strategy="future", k=4, n_envs=2, capacity=1000, batch_size=500) -> HindsightReplayBuffer:
    return HindsightReplayBuffer(capacity, _space(), 1, 0.9, batch_size, _spec(), strategy, k, n_envs, seed=0)


def _fill(buf, ends: dict[int, list[tuple[int, str]]], steps: int):
    """Step ``n_envs`` envs for ``steps`` steps; ``ends[i]`` lists (step, 'trunc'|'crash') where env i's episodes end.

    The achieved goal after step t of env i is (t + 1, i): a goal names the step and env it came from.
    """
    n = buf.n_envs
    for t in range(steps):
        ach = np.array([[t, i] for i in range(n)], np.float32)
        nxt = np.array([[t + 1, i] for i in range(n)], np.float32)
        des = np.full((n, 2), SENTINEL, np.float32)
        kinds = [dict(ends.get(i, [])).get(t) for i in range(n)]
        crashed = np.array([kind == "crash" for kind in kinds])
        reward = -np.abs(nxt - des).sum(-1) + CRASH_PENALTY * crashed
        buf.add({"observation": ach, "achieved_goal": ach, "desired_goal": des}, np.zeros((n, 1)), reward,
                {"observation": nxt, "achieved_goal": nxt, "desired_goal": des}, crashed.astype(np.float32))
        done = np.array([kind is not None for kind in kinds])
        if done.any():
            buf.end_episodes(done)


def _episodes(ends, n_envs):
    """(start, end) of every finished episode per env, from the same ``ends`` table."""
    out = {}
    for i in range(n_envs):
        start = 0
        out[i] = []
        for end, _ in sorted(ends.get(i, [])):
            out[i].append((start, end))
            start = end + 1
    return out


ENDS = {0: [(3, "crash"), (9, "trunc"), (15, "trunc")], 1: [(6, "trunc"), (12, "crash"), (15, "trunc")]}


@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
def test_goals_come_only_from_the_allowed_steps_of_the_same_episode(strategy):
    buf = _buffer(strategy)
    _fill(buf, ENDS, 16)
    episodes = _episodes(ENDS, 2)
    b = buf.sample()
    goal = b.obs["desired_goal"]
    rows = (goal[:, 0] != SENTINEL).nonzero().squeeze(1)
    assert len(rows) == 400
    for j in rows.tolist():
        t, env = int(b.obs["achieved_goal"][j, 0]), int(b.obs["achieved_goal"][j, 1])
        g_step, g_env = int(goal[j, 0]) - 1, int(goal[j, 1])  # goal (t'+1, i) is the achieved goal after step t'
        start, end = next(e for e in episodes[env] if e[0] <= t <= e[1])
        assert g_env == env
        lo = {"future": t, "final": end, "episode": start}[strategy]
        assert lo <= g_step <= end, (strategy, t, g_step, start, end)
        assert torch.equal(b.next_obs["desired_goal"][j], goal[j])
    # every allowed step is drawn for 'future' and 'episode' (not just the first or the last)
    if strategy != "final":
        steps = {int(goal[j, 0]) - 1 - int(b.obs["achieved_goal"][j, 0]) for j in rows.tolist()}
        assert 0 in steps and max(steps) >= 5


def test_recomputed_reward_and_termination_follow_compute_reward():
    buf = _buffer("future")
    _fill(buf, ENDS, 16)
    b = buf.sample()
    spec = _spec()
    ach, goal = b.next_obs["achieved_goal"], b.obs["desired_goal"]
    t = b.obs["achieved_goal"][:, 0].long()
    env = b.obs["achieved_goal"][:, 1].long()
    crashed = torch.where(env == 0, (t == 3).float(), (t == 12).float())
    want_r = spec.compute_reward(ach, goal) + CRASH_PENALTY * crashed
    torch.testing.assert_close(b.reward, want_r)
    success = spec.is_success(ach, goal).float()
    want_discount = 0.9 * (1 - torch.maximum(crashed, success))
    torch.testing.assert_close(b.discount, want_discount)
    relabelled = goal[:, 0] != SENTINEL
    # the goal achieved at the transition's own step is a success: terminal in the target
    own = relabelled & (goal[:, 0] == ach[:, 0])
    assert own.any() and bool((b.discount[own] == 0).all())
    # original rows are never successes here, so only crashes end them
    assert bool((b.discount[~relabelled] == 0.9 * (1 - crashed[~relabelled])).all())


@pytest.mark.parametrize("k,fraction", [(4, 4 / 5), (1, 1 / 2), (9, 9 / 10)])
def test_relabelled_fraction_is_k_over_k_plus_1(k, fraction):
    buf = _buffer("future", k=k)
    _fill(buf, ENDS, 16)
    b = buf.sample()
    relabelled = (b.obs["desired_goal"][:, 0] != SENTINEL).float().mean().item()
    assert relabelled == pytest.approx(fraction)


def test_running_and_overwritten_episodes_are_never_sampled():
    # capacity 20 per env: after 30 steps the first episodes are partly overwritten
    ends = {0: [(4, "trunc"), (17, "trunc"), (24, "trunc")], 1: [(11, "trunc"), (26, "trunc")]}
    buf = _buffer("episode", n_envs=2, capacity=40)
    _fill(buf, ends, 30)
    for _ in range(20):
        b = buf.sample()
        t = b.obs["achieved_goal"][:, 0].long()
        env = b.obs["achieved_goal"][:, 1].long()
        # env 0: only [5, 17] partly overwritten (steps < 10 gone), [18, 24] whole, [25, 29] running
        # env 1: [0, 11] overwritten, [12, 26] whole, [27, 29] running
        ok0 = (env == 0) & (t >= 18) & (t <= 24)
        ok1 = (env == 1) & (t >= 12) & (t <= 26)
        assert bool((ok0 | ok1).all()), sorted(set(zip(env.tolist(), t.tolist())))
        g = b.obs["desired_goal"]
        rel = g[:, 0] != SENTINEL
        g_step = g[rel, 0].long() - 1
        assert bool(((env[rel] == 0) & (g_step >= 18) & (g_step <= 24) | (env[rel] == 1) & (g_step >= 12) & (g_step <= 26)).all())


def test_before_any_episode_ends_batches_keep_their_real_goals():
    buf = _buffer("future")
    _fill(buf, {}, 10)
    b = buf.sample()
    assert bool((b.obs["desired_goal"][:, 0] == SENTINEL).all())


def test_state_dict_round_trip_samples_the_same():
    buf = _buffer("future")
    _fill(buf, ENDS, 16)
    other = _buffer("future")
    other.load_state_dict(buf.state_dict())
    a, b = buf.sample(), other.sample()
    for key in a.obs:
        assert torch.equal(a.obs[key], b.obs[key])
    assert torch.equal(a.reward, b.reward) and torch.equal(a.discount, b.discount)


def test_her_on_an_env_without_goal_leaves_is_a_one_line_error():
    cfg = load_config("pendulum", ["buffer.her_strategy=future"])
    with pytest.raises(ConfigError, match="goal leaves"):
        make_replay(env_spec(cfg.env), 1000, 0.99, 4, her_strategy="future")
    with pytest.raises(ConfigError, match="her_strategy"):
        load_config("pendulum", ["buffer.her_strategy=futur"])


def test_parallel_envs_relabel_within_their_own_episode():
    """Two async envs: every hindsight goal is an achieved goal of the same env's same episode."""
    from softac.envs import make_vector_env
    from softac.train.collector import Collector

    cfg = load_config("pendulum", [f"env.id={POINT_GOAL_ID}", "env.n_envs=2", "buffer.her_strategy=future",
                                   "buffer.capacity=2000", "algo.batch_size=256"])
    envs = make_vector_env(cfg.env)
    try:
        buf = make_replay(env_spec(cfg.env), cfg.buffer.capacity, cfg.algo.gamma, cfg.algo.batch_size, n_envs=2,
                          her_strategy="future", her_k=cfg.buffer.her_k)
        col = Collector(envs, buf)
        col.reset(0)
        rng = np.random.default_rng(0)
        for _ in range(150):
            col.step(rng.uniform(-1, 1, (2, 2)).astype(np.float32))
    finally:
        envs.close()
    assert isinstance(buf, HindsightReplayBuffer) and buf.n_envs == 2
    b = buf.sample()
    size = buf.size
    ach = buf.next_obs["achieved_goal"][:size]
    for j in range(len(b.reward)):
        # find the stored transition and its episode; the goal must be one of that episode's achieved goals
        hit = ((buf.obs["observation"][:size] == b.obs["observation"][j]).all(-1)
               & (buf.action[:size] == b.action[j]).all(-1)).nonzero().squeeze(1)
        assert len(hit) == 1
        s = int(hit[0])
        env, start, end = s % 2, int(buf.ep_start[s]), int(buf.ep_end[s])
        slots = torch.tensor([(t % buf.T) * 2 + env for t in range(start, end + 1)])
        goal = b.obs["desired_goal"][j]
        assert bool((ach[slots] == goal).all(-1).any()) or torch.equal(goal, buf.obs["desired_goal"][s])


def test_sac_her_learns_the_sparse_point_goal_task(tmp_path):
    """SAC+HER goes from ~2 % (random or untrained) to most goals reached in 2,000 steps (fixed seed)."""
    from softac.train.loop import train

    common = [f"env.id={POINT_GOAL_ID}", "algo.hidden_sizes=[64,64]", "algo.learning_starts=300",
              "algo.batch_size=128", "run.total_steps=2000", "run.eval_every=2000", "run.eval_episodes=50",
              "run.checkpoint_every=100000", "run.progress=false", "run.threads=1", "run.seed=1"]
    her = train(load_config("pendulum", common + ["buffer.her_strategy=future"]), run_dir=tmp_path / "her")
    assert her.final_eval["success_rate"] >= 0.7, her.final_eval


def test_a_goal_env_with_only_compute_reward_gets_a_spec():
    class Bare(gym.Env):
        observation_space = _space()
        action_space = gym.spaces.Box(-1, 1, (1,))

        def compute_reward(self, a, d, info):
            return -np.linalg.norm(a - d, axis=-1)

    spec = goal_spec_of(Bare())
    a, d = torch.tensor([[0.0, 0.0], [3.0, 4.0]]), torch.zeros(2, 2)
    torch.testing.assert_close(spec.compute_reward(a, d), torch.tensor([0.0, -5.0]))
    assert not spec.terminate_on_success


@pytest.mark.parametrize("learner", ["sac", "td3"])
def test_trainer_with_parallel_envs_gets_a_per_env_hindsight_buffer(tmp_path, learner):
    """Any off-policy learner trains on the hindsight buffer unchanged (TD3, and DDPG as its setting)."""
    from softac.train.loop import Trainer

    cfg = load_config("pendulum", [f"algo={learner}", f"env.id={POINT_GOAL_ID}", "env.n_envs=2",
                                   "buffer.her_strategy=final",
                                   "buffer.capacity=1000", "algo.hidden_sizes=[32]", "algo.learning_starts=100",
                                   "algo.batch_size=32", "run.total_steps=160", "run.eval_every=1000",
                                   "run.checkpoint_every=1000", "run.progress=false", "run.threads=1"])
    from softac.log import RunLogger

    trainer = Trainer(cfg, tmp_path)
    try:
        log = RunLogger(tmp_path, tensorboard=False)
        trainer.run(log)
        log.close()
        buf = trainer.buffer
        assert isinstance(buf, HindsightReplayBuffer) and buf.n_envs == 2 and buf.t == 80
        assert trainer.updates > 0 and bool(torch.isfinite(trainer.loss_sum))
        # every finished episode of each env is a run of consecutive steps of that env only
        done = buf.ep_end[:buf.size] >= 0
        slots = done.nonzero().squeeze(1)
        env, t = slots % 2, buf.step_of[slots]
        assert bool(((buf.ep_start[slots] <= t) & (t <= buf.ep_end[slots])).all())
        assert bool((torch.as_tensor(buf.cur_start) <= buf.t).all()) and int(env.min()) == 0 and int(env.max()) == 1
    finally:
        trainer.close()
