"""Image replay: stacks rebuilt at sample time equal the stacks the env emitted, never across episodes."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from softac.buffers import ReplayBuffer
from softac.buffers import make_replay
from softac.buffers.frames import FrameReplayBuffer
from softac.envs.make import env_spec

S = 4


def _space():
    return gym.spaces.Dict({"image": gym.spaces.Box(0, 2**30, (S, 3), np.int32),
                            "state": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)})


class _Stacks:
    """n envs whose frame (episode id, step, env) is unique; episodes of 1..3 steps, some truncated."""

    def __init__(self, n, rng):
        self.n, self.rng, self.episodes = n, rng, 0
        self.stack = np.zeros((n, S, 3), np.int32)
        self.step_i = np.zeros(n, np.int64)
        self.length = np.zeros(n, np.int64)
        self.ep = np.zeros(n, np.int64)
        for i in range(n):
            self._reset(i)

    def _reset(self, i):
        self.episodes += 1
        self.ep[i], self.step_i[i], self.length[i] = self.episodes, 0, self.rng.integers(1, 4)
        self.stack[i] = [self.episodes, 0, i]  # the reset pads the stack with its first frame

    def obs(self):
        return {"image": self.stack.copy(), "state": self.stack[:, -1, :2].astype(np.float32)}

    def step(self):
        self.step_i += 1
        self.stack[:, :-1] = self.stack[:, 1:]
        self.stack[:, -1] = np.stack([self.ep, self.step_i, np.arange(self.n)], 1)
        done = self.step_i >= self.length
        terminated = done & (self.rng.random(self.n) < 0.5)
        final = self.obs()
        for i in np.flatnonzero(done):
            self._reset(i)
        return final, terminated, done


def _fill(buffers, n_envs, adds, seed=0):
    rng = np.random.default_rng(seed)
    env = _Stacks(n_envs, rng)
    obs = env.obs()
    for _ in range(adds):
        action = rng.uniform(-1, 1, (n_envs, 1)).astype(np.float32)
        reward = rng.normal(size=n_envs).astype(np.float32)
        next_obs, terminated, _ = env.step()
        for b in buffers:
            b.add(obs, action, reward, next_obs, terminated)
        obs = env.obs()


@pytest.mark.parametrize("n_envs", [1, 3])
def test_stacks_match_what_the_env_emitted_across_episode_ends_and_ring_wraps(n_envs):
    naive = ReplayBuffer(10_000, _space(), 1, 0.9, 8)
    frames = FrameReplayBuffer(60, _space(), 1, 0.9, 8, frame_keys=("image",), n_envs=n_envs)
    _fill([naive, frames], n_envs, 300)
    # Episodes of 1..3 steps need more than 1.04 frames per transition: the oldest ones were dropped.
    assert 0 < len(frames) <= 60
    k = len(frames)
    got = frames.gather(frames.index(torch.arange(k)))
    want = torch.arange(len(naive) - k, len(naive))
    for key in ("image", "state"):
        assert torch.equal(got.obs[key], naive.obs[key][want]), key
        assert torch.equal(got.next_obs[key], naive.next_obs[key][want]), key
    assert torch.equal(got.action, naive.action[want])
    assert torch.equal(got.reward, naive.reward[want])
    assert torch.allclose(got.discount, 0.9 * (1 - naive.terminated[want]))
    # A stack never mixes episodes: every frame of obs and next_obs has the same episode id.
    for leaf in (got.obs["image"], got.next_obs["image"]):
        assert torch.all(leaf[:, :, 0] == leaf[:, -1:, 0])


def test_sample_is_uniform_over_valid_transitions_and_memory_bound():
    frames = FrameReplayBuffer(40, _space(), 1, 0.99, 512, frame_keys=("image",))
    _fill([frames], 1, 200, seed=1)
    batch = frames.sample()
    assert torch.all(batch.obs["image"][:, :, 0] == batch.obs["image"][:, -1:, 0])
    assert torch.all(batch.next_obs["image"][:, :-1] == batch.obs["image"][:, 1:])
    # Memory: frame slots per transition for a 1e6 buffer (the stack of 4 costs 8 frames naively).
    tiny = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (S, 1, 1), np.uint8)})
    big = FrameReplayBuffer(1_000_000, tiny, 3, 0.99, 2, frame_keys=("image",))
    assert big.frames_per_transition <= 1.05


def test_a_leaf_that_does_not_slide_is_refused():
    frames = FrameReplayBuffer(10, _space(), 1, 0.9, 2, frame_keys=("image",))
    obs = {"image": np.zeros((1, S, 3), np.int32), "state": np.zeros((1, 2), np.float32)}
    bad = {"image": np.ones((1, S, 3), np.int32), "state": np.zeros((1, 2), np.float32)}
    with pytest.raises(ValueError, match="not a frame stack"):
        frames.add(obs, np.zeros((1, 1)), np.zeros(1), bad, np.zeros(1))


def test_the_spec_gives_async_envs_the_frame_buffer_and_no_worker_is_asked():
    from softac.config import Config, replace
    from softac.envs import make_vector_env

    racing = replace(Config(), **{"env.id": "softac/Racing-v0", "env.n_envs": 2, "env.kwargs": {"size": 16}})
    spec = env_spec(racing.env)
    assert spec.frame_stacks == ("image",)
    buf = make_replay(spec, 1000, 0.99, 4, n_envs=2)
    assert isinstance(buf, FrameReplayBuffer) and buf.frame_keys == ("image",)
    plain = replace(Config(), **{"env.id": "Pendulum-v1", "env.n_envs": 2})
    envs = make_vector_env(plain.env)
    try:
        assert not isinstance(make_replay(env_spec(plain.env), 1000, 0.99, 4, n_envs=2), FrameReplayBuffer)
        envs.reset(seed=0)
        envs.step(np.zeros((2, 1), np.float32))  # the workers are still alive
    finally:
        envs.close()


def test_racing_env_gets_the_frame_buffer_and_keeps_the_true_final_frame():
    import softac  # noqa: F401
    from softac.envs import make_vector_env
    from softac.train.collector import Collector

    from softac.config import Config, replace

    cfg = replace(Config(), **{"env.id": "softac/Racing-v0", "env.kwargs": {"max_frames": 30, "size": 16},
                               "buffer.capacity": 200})
    envs = make_vector_env(cfg.env)
    spec = env_spec(cfg.env)
    assert spec.frame_stacks == ("image",)
    space = envs.single_observation_space
    frames = make_replay(spec, cfg.buffer.capacity, cfg.algo.gamma, cfg.algo.batch_size)
    assert isinstance(frames, FrameReplayBuffer)
    naive = ReplayBuffer(200, space, 3, 0.99, 4)

    class Tee:
        def add(self, *args):
            frames.add(*args)
            naive.add(*args)

    collector = Collector(envs, Tee())
    collector.reset(0)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(100):
        ends += len(collector.step(np.stack([rng.uniform(-1, 1, 3)]).astype(np.float32)))
    envs.close()
    assert ends >= 3
    got = frames.gather(frames.index(torch.arange(len(frames))))
    want = torch.arange(len(naive) - len(frames), len(naive))
    assert torch.equal(got.obs["image"], naive.obs["image"][want])
    assert torch.equal(got.next_obs["image"], naive.next_obs["image"][want])
    assert torch.equal(got.obs["state"], naive.obs["state"][want])


def test_batches_carry_only_the_leaves_the_learner_reads(tmp_path):
    """A learner that reads no frames (the state-only agent) gets batches without them: the same transitions,
    without the cost of rebuilding stacks; the Trainer passes the leaves its actor and critics read."""
    full = FrameReplayBuffer(64, _space(), 1, 0.99, 8, seed=3, n_envs=2)
    state_only = FrameReplayBuffer(64, _space(), 1, 0.99, 8, seed=3, n_envs=2, sample_keys=("state",))
    _fill([full, state_only], 2, 40)
    a, b = full.sample(), state_only.sample()
    assert set(a.obs) == {"image", "state"} and set(b.obs) == set(b.next_obs) == {"state"}
    for k in ("action", "reward", "discount"):
        assert torch.equal(getattr(a, k), getattr(b, k))
    assert torch.equal(a.obs["state"], b.obs["state"]) and torch.equal(a.next_obs["state"], b.next_obs["state"])

    import softac  # noqa: F401
    from softac.config import load_config
    from softac.train.loop import Trainer, prepare_run_dir

    for preset, leaves in (("racing-state", {"state"}), ("racing-asymmetric", {"image", "state"})):
        cfg = load_config(preset, ["env.kwargs.size=40", "buffer.capacity=100", "run.progress=false"])
        prepare_run_dir(tmp_path / preset, False, False)
        trainer = Trainer(cfg, tmp_path / preset)
        try:
            assert set(trainer.buffer._alloc(1).obs) == leaves, preset
        finally:
            trainer.close()


def _same_contents(a, b):
    k = len(a)
    assert len(b) == k and a.start == b.start
    got, want = b.gather(b.index(torch.arange(k))), a.gather(a.index(torch.arange(k)))
    for key in ("image", "state"):
        assert torch.equal(got.obs[key], want.obs[key]) and torch.equal(got.next_obs[key], want.next_obs[key])
    assert torch.equal(got.action, want.action) and torch.equal(got.reward, want.reward)
    assert torch.equal(b.sample().obs["image"], a.sample().obs["image"])  # the sampler's state too


@pytest.mark.parametrize("adds", [30, 300], ids=["partly-filled", "wrapped"])
def test_checkpoint_holds_only_the_written_part_and_round_trips(adds):
    make = lambda: FrameReplayBuffer(100, _space(), 1, 0.9, 8, frame_keys=("image",), n_envs=2)
    a = make()
    _fill([a], 2, adds)
    state = a.state_dict()
    written = min(a.frames_written, a.n_frames)
    assert state["prev"].shape[0] == written and state["action"].shape[0] == min(2 * adds, 100)
    b = make()
    b.load_state_dict(state)
    _same_contents(a, b)
    # Both go on identically: the next adds land in the same slots and read the same stacks.
    _fill([a, b], 2, 20, seed=5)
    _same_contents(a, b)


def test_a_checkpoint_of_the_whole_allocation_still_loads():
    """Checkpoints written before the prefix format held every slot and no sizes."""
    make = lambda: FrameReplayBuffer(100, _space(), 1, 0.9, 8, frame_keys=("image",))
    a = make()
    _fill([a], 1, 30)
    old = {**a.state_dict(), "frames": {k: v.clone() for k, v in a.frames.items()}, "prev": a.prev.clone(),
           "frame_step": torch.as_tensor(a._frame_step.copy()), "oldest_frame": torch.as_tensor(a._oldest_frame.copy()),
           **{n: getattr(a, n).clone() for n in ("obs_frame", "next_frame", "action", "reward", "terminated")},
           "obs": {k: v.clone() for k, v in a.obs.items()}, "next_obs": {k: v.clone() for k, v in a.next_obs.items()}}
    del old["n_frames"], old["capacity"]
    b = make()
    b.load_state_dict(old)
    _same_contents(a, b)
    with pytest.raises(ValueError, match="capacity is 50"):
        FrameReplayBuffer(50, _space(), 1, 0.9, 8, frame_keys=("image",)).load_state_dict(a.state_dict())
