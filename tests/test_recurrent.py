"""Recurrent SAC: sequence replay windows, masked losses, per-env memory, exact resume, ONNX export with explicit
state, partially observed envs, and LSTM SAC beating MLP SAC on a task only a memory can solve."""
import copy

import gymnasium as gym
import numpy as np
import pytest
import torch

from softac.buffers import make_replay
from softac.buffers.sequence import SequenceReplay, SequenceSettings
from softac.config import ConfigError, load_config
from softac.envs import make_env
from softac.envs.make import env_spec
from softac.algos import make_algo


class CueEnv(gym.Env):
    """A cue of +-1 shown at the first step only, then zeros; every step pays ``cue * a``. The first step's reward
    needs no memory; the other ``length - 1`` do. Without a memory the best expected return is 1, with one
    ``length``."""

    def __init__(self, length: int = 5):
        self.length = length
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cue, self.t = float(self.np_random.choice([-1.0, 1.0])), 0
        return np.array([self.cue], np.float32), {}

    def step(self, action):
        self.t += 1
        reward = self.cue * float(np.clip(action[0], -1, 1))
        return np.zeros(1, np.float32), reward, False, self.t >= self.length, {}


def _cfg(*overrides):
    return load_config("pendulum", ["algo.hidden_sizes=[32,32]", "algo.memory_hidden=16", "algo.batch_size=8",
                                    "algo.sequence_length=6", "algo.learning_starts=40", "run.total_steps=120",
                                    "run.eval_every=100000", "run.eval_episodes=1", "run.checkpoint_every=60",
                                    "run.log_every=50", "run.progress=false", "buffer.capacity=2000",
                                    "algo.memory=lstm", "env.pomdp.mask=velocities", "env.max_episode_steps=50",
                                    *overrides])


# --------------------------------------------------------------------------- sequence replay
def _filled(n_envs=2, lengths=((3, 5, 2, 6), (4, 4, 7)), terminated_last=True, settings=None, capacity=64):
    """A sequence replay fed ``n_envs`` streams whose episodes have the given lengths; each observation encodes
    (env, episode, step) as ``100 * env + 10 * episode + step``; an env's episodes alternate terminated and
    truncated endings, starting with a termination."""
    space = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)})
    settings = settings or SequenceSettings(length=5, burn_in=2)
    buf = SequenceReplay(capacity, space, 1, 0.9, 256, settings, n_envs=n_envs, seed=0)
    plans = [[(e, t, t == n - 1, e % 2 == 0) for e, n in enumerate(ls) for t in range(n)] for ls in lengths]
    steps = min(len(p) for p in plans)
    for k in range(steps):
        code = lambda i, e, t: np.float32(100 * i + 10 * e + t)
        obs = {"obs": np.array([[code(i, *plans[i][k][:2])] for i in range(n_envs)])}
        nxt = {"obs": np.array([[code(i, plans[i][k][0], plans[i][k][1] + 1)] for i in range(n_envs)])}
        ends = np.array([plans[i][k][2] for i in range(n_envs)])
        term = np.array([float(plans[i][k][2] and plans[i][k][3]) for i in range(n_envs)])
        buf.add(obs, np.array([[code(i, *plans[i][k][:2]) / 1000] for i in range(n_envs)]), obs["obs"][:, 0],
                nxt, term)
        if ends.any():
            buf.end_episodes(ends)
    return buf


def test_windows_never_cross_episode_ends_and_keep_terminated_apart_from_truncated():
    buf = _filled()
    batch = buf.windows_at(torch.arange(len(buf)))
    inputs = batch.obs.inputs
    w, b, length = batch.windows, inputs.burn_in, batch.length
    first = inputs.obs["obs"][:, 0, 0]
    # o_0 then s'_0..s'_{T-1}: within an episode every position is o_k of the start's episode, k steps on.
    pos = inputs.obs["obs"][:, 1:, 0]
    valid = torch.zeros(w, b + length, dtype=torch.bool)
    valid[:, b:] = batch.mask.reshape(w, length).bool()
    for i in range(w):
        code = int(first[i])
        env, ep, t0 = code // 100, code // 10 % 10, code % 10
        for k in range(b + length):
            if k >= b and not valid[i, k]:  # padding: zeroed, and every later step too
                assert pos[i, k] == 0 and not valid[i, k:].any()
                break
            if k >= b:
                assert int(pos[i, k]) == 100 * env + 10 * ep + t0 + k + 1  # s'_k of the same episode
                # the previous action of position k + 1 is a_k, of the same episode
                assert inputs.prev_action[i, k + 1, 0] == pytest.approx((100 * env + 10 * ep + t0 + k) / 1000)
    # The previous action and reward of an episode's first step are zero.
    starts = torch.tensor([int(c) % 10 == 0 for c in first])
    assert (inputs.prev_action[starts, 0] == 0).all() and (inputs.prev_reward[starts, 0] == 0).all()
    # A termination ends a window with discount 0, a truncation keeps gamma; padding has neither.
    disc = batch.discount.reshape(w, length)
    rows = batch.mask.reshape(w, length)
    last = [(i, int(rows[i].sum()) - 1) for i in range(w) if 0 < rows[i].sum() < length]
    assert last, "some windows must end inside"
    for i, k in last:
        ep = int(first[i]) // 10 % 10
        assert disc[i, k] == pytest.approx(0.0 if ep % 2 == 0 else 0.9)
        assert (disc[i, k + 1:] == 0).all()
    live = disc[rows.bool()]
    assert ((live == 0) | torch.isclose(live, torch.tensor(0.9))).all()


def test_stored_state_sampling_returns_the_state_that_was_stored():
    written = []

    def source(n):  # a distinct state per stored transition: its count
        written.append(len(written))
        return torch.full((n, 3), float(len(written) - 1)) + torch.arange(n)[:, None] * 0.5

    buf = _filled(settings=SequenceSettings(length=4, burn_in=1, state_sizes={"actor": 2, "critic": 1},
                                            state_source=source))
    start = torch.tensor([0, 1, 6, 9])
    batch = buf.windows_at(start)
    state = batch.obs.inputs.start_state
    # slot s was written at vector step s // 2 by env s % 2
    want = torch.tensor([s // 2 + 0.5 * (s % 2) for s in start.tolist()])
    assert torch.equal(state["actor"], want[:, None].expand(4, 2)) and torch.equal(state["critic"][:, 0], want)


def test_her_with_sequences_is_refused_in_one_line():
    spec = env_spec(load_config("pendulum").env)  # refused before the goal contract is looked at
    with pytest.raises(ConfigError, match="buffer.her_strategy=future: hindsight.*recurrent") as e:
        make_replay(spec, 1000, 0.99, 8, her_strategy="future", sequences=SequenceSettings(4, 0))
    assert "\n" not in str(e.value)


# --------------------------------------------------------------------------- the masked update
def _algo_and_batch(seed=0, **kw):
    cfg = _cfg(*[f"algo.{k}={v}" for k, v in kw.items()])
    torch.manual_seed(seed)
    spec = env_spec(cfg.env)
    algo = make_algo(cfg.algo, spec.observation_space, spec.action_dim)
    buf = make_replay(spec, 400, cfg.algo.gamma, 6, sequences=algo.replay_sequences)
    rng = np.random.default_rng(seed)
    for t in range(300):  # episodes of 7 steps: windows of 2 + 6 steps often reach past an end
        o = {"obs": rng.normal(size=(1, 2)).astype(np.float32)}
        buf.add(o, rng.uniform(-1, 1, (1, 1)), rng.normal(size=1), {"obs": rng.normal(size=(1, 2)).astype(np.float32)},
                np.array([float(t % 14 == 13)]))
        if t % 7 == 6:
            buf.end_episodes(np.ones(1, bool))
    return algo, buf


def _updated(algo, batch):
    algo = copy.deepcopy(algo)
    torch.manual_seed(123)
    algo.update(batch)
    return torch.cat([p.detach().flatten() for m in (algo.actor, algo.critic) for p in m.parameters()])


def _metrics(algo, batch):
    algo = copy.deepcopy(algo)
    torch.manual_seed(123)
    return algo.update(batch)


@pytest.mark.parametrize("critic", ["expected", "quantile"])
def test_burn_in_and_padded_steps_carry_no_loss(critic):
    algo, buf = _algo_and_batch(burn_in=2, critic=critic)
    batch = buf.windows_at(torch.tensor([0, 3, 5, 16, 40, 60]))
    w, length = batch.windows, batch.length
    mask = batch.mask.reshape(w, length)
    assert (mask == 0).any() and (mask == 1).any()
    base = _updated(algo, batch)
    # Padded steps: their rewards, discounts, actions and (later) observations changed -> the same update.
    pad = copy.deepcopy(batch)
    bad = ~mask.bool()
    pad.reward.reshape(w, length)[bad] = 1e3
    pad.discount.reshape(w, length)[bad] = 0.5
    pad.action.reshape(w, length, -1)[bad] = 0.9
    inputs = pad.obs.inputs  # position k + 1 of the inputs is step k's s' (shared by obs and next_obs)
    later = torch.zeros_like(inputs.prev_reward, dtype=torch.bool)
    later[:, 1 + 2:] = bad
    inputs.obs["obs"][later] = 7.0
    assert torch.equal(_updated(algo, pad), base)
    # ...and the logged figures are those of the steps that carry loss.
    logged = [_metrics(algo, b) for b in (batch, pad)]
    assert all(torch.equal(logged[0][k], logged[1][k]) for k in ("q", "entropy", "loss_q", "loss_pi"))
    # Burn-in steps carry no loss: with windows apart, their rewards and terminations do not matter...
    apart = torch.tensor([0, 40, 80, 120, 160, 200])
    base_apart = _updated(algo, buf.windows_at(apart))
    rows = buf.window_slots(apart)[0][:, :2].reshape(-1)
    buf.reward[rows] += 50.0
    buf.terminated[rows] = 1 - buf.terminated[rows]
    assert torch.equal(_updated(algo, buf.windows_at(apart)), base_apart)
    # ...and no gradient reaches back into them (they only build the state, R2D2): d J_Q / d o_k is 0 for k < B.
    burn = buf.windows_at(apart)
    obs = burn.obs.inputs.obs["obs"].requires_grad_(True)
    q = algo.critic(burn.obs, burn.action)  # [N, B] or TQC's [N, B, M]
    algo.critic_loss(q, torch.zeros_like(q[0]), burn.mask).backward()
    assert (obs.grad[:, :2] == 0).all() and obs.grad[:, 2:].abs().sum() > 0
    # ...while a step that carries loss does.
    live = copy.deepcopy(batch)
    live.reward.reshape(w, length)[mask.bool()] += 1.0
    assert not torch.allclose(_updated(algo, live), base)


def test_masked_quantile_loss_is_the_loss_of_the_steps_that_carry_it():
    """TQC's J_Z with a mask is the mean over the masked-in steps only: the by-hand example of test_tqc (critics
    theta = [0, 1] and [2, 2] against atoms [0.5, 3]: 1.8125 / 4 + 1.5 / 4) beside a padded step of huge error."""
    from softac.losses.tqc import quantile_critic_loss

    theta = torch.tensor([[[0.0, 1.0], [50.0, -50.0]], [[2.0, 2.0], [9.0, 9.0]]], requires_grad=True)  # [2, B=2, 2]
    y = torch.tensor([[0.5, 3.0], [-70.0, 80.0]])
    loss = quantile_critic_loss(theta, y, torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(loss, torch.tensor(1.8125 / 4 + 1.5 / 4))
    loss.backward()
    assert (theta.grad[:, 1] == 0).all() and (theta.grad[:, 0] != 0).all()
    both = quantile_critic_loss(theta, y)
    torch.testing.assert_close(quantile_critic_loss(theta, y, torch.ones(2)), both)
    assert both > 10 * loss


# --------------------------------------------------------------------------- collection, resume, export
def test_memory_resets_at_each_envs_episode_end_in_a_vector_env():
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    from softac.train.collector import Collector
    from softac.algos.common import obs_to_tensor

    cfg = _cfg("env.pomdp.mask=none")
    fns = [lambda n=n: make_env(cfg.env, factory=lambda: gym.wrappers.TimeLimit(CueEnv(50), n)) for n in (3, 6)]
    envs = SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    torch.manual_seed(0)
    spec = env_spec(cfg.env, factory=lambda: CueEnv())
    algo = make_algo(cfg.algo, spec.observation_space, spec.action_dim)
    alone = [copy.deepcopy(algo) for _ in range(2)]
    col = Collector(envs)
    obs = col.reset(seed=0)
    for step in range(8):
        action = algo.act(obs_to_tensor(obs, "cpu"), deterministic=True).numpy()
        # The same env alone, with its own memory (a fresh one where its episode began anew): the same action.
        for i, single in enumerate(alone):
            if step == (3, 6)[i]:
                single.memory.memory = None
            got = single.act(obs_to_tensor({k: v[i:i + 1] for k, v in obs.items()}, "cpu"), deterministic=True)
            assert torch.allclose(got[0], torch.as_tensor(action[i]), atol=1e-6), (step, i)
        col.step(action)
        algo.observe(col.transition)
        for i, single in enumerate(alone):
            t = col.transition
            single.observe(type(t)({k: v[i:i + 1] for k, v in t.obs.items()}, t.action[i:i + 1], t.reward[i:i + 1],
                                   {}, t.terminated[i:i + 1], t.done[i:i + 1]))
        obs = col.obs
        done = col.transition.done
        state = algo.memory.memory["state"]["actor"]
        assert torch.equal(state[done], torch.zeros_like(state[done]))
        assert (state[~done] != 0).any(dim=1).all()
    envs.close()


@pytest.fixture(scope="module")
def lstm_run(tmp_path_factory):
    from softac.train import train

    d = tmp_path_factory.mktemp("lstm")
    cfg = _cfg("buffer.save_with_checkpoint=true", "algo.memory_start=stored", "algo.burn_in=2")
    return cfg, d, train(cfg, run_dir=d / "full")


def test_checkpoint_resume_gives_the_same_next_updates(lstm_run):
    from softac.policy import load_learner
    from softac.train import train

    cfg, d, _ = lstm_run
    half = _cfg("buffer.save_with_checkpoint=true", "algo.memory_start=stored", "algo.burn_in=2",
                "run.total_steps=60")
    train(half, run_dir=d / "half")
    train(cfg, resume=True, run_dir=d / "half")
    (_, full, sf), (_, resumed, sr) = load_learner(d / "full"), load_learner(d / "half")
    for name in ("actor", "critic", "critic_target"):
        for (k, a), b in zip(getattr(full, name).state_dict().items(), getattr(resumed, name).state_dict().values()):
            assert torch.equal(a, b), (name, k)
    assert torch.equal(sf["algo"]["memory"]["state"]["actor"], sr["algo"]["memory"]["state"]["actor"])


def test_exported_recurrent_actor_matches_pytorch_over_an_episode(lstm_run):
    import onnxruntime as ort

    from softac.export import export_onnx
    from softac.policy import load_learner

    cfg, d, _ = lstm_run
    info = export_onnx(d / "full")
    assert info["inputs"] == ["obs", "prev_action", "state"] and info["max_abs_diff"] < 1e-4
    session = ort.InferenceSession(info["path"], providers=["CPUExecutionProvider"])
    _, algo, _ = load_learner(d / "full")
    actor = algo.actor
    env = make_env(cfg.env)
    obs, _ = env.reset(seed=5)
    actor.reset_memory()
    prev, state, worst, steps, done = np.zeros((1, 1), np.float32), np.zeros((1, 32), np.float32), 0.0, 0, False
    while not done:
        with torch.no_grad():
            want = actor.act({"obs": torch.as_tensor(obs["obs"])[None]}, True).numpy()
        got, _, state = session.run(None, {"obs": obs["obs"][None], "prev_action": prev, "state": state})
        worst = max(worst, float(np.abs(want - (got + 2) / 4 * 2 + 1).max()))  # Pendulum's torque in [-2, 2]
        prev = want.astype(np.float32)
        obs, _, term, trunc, _ = env.step(want[0])
        steps, done = steps + 1, term or trunc
    assert steps == 50 and worst < 1e-4


# --------------------------------------------------------------------------- partially observed envs
def test_pendulum_novel_keeps_cos_sin_and_refuses_unknown_envs():
    env = make_env(load_config("pendulum", ["env.pomdp.mask=velocities"]).env)
    obs, _ = env.reset(seed=0)
    th = env.unwrapped.state[0]
    assert obs["obs"].shape == (2,) and np.allclose(obs["obs"], [np.cos(th), np.sin(th)], atol=1e-6)
    env = make_env(load_config("pendulum", ["env.pomdp.mask=positions"]).env)
    obs, _ = env.reset(seed=0)
    assert np.allclose(obs["obs"], [env.unwrapped.state[1]], atol=1e-6)
    env = make_env(load_config("pendulum", ["env.pomdp.flicker_p=0.5"]).env)
    env.reset(seed=0)
    zeroed = [not env.step(np.zeros(1))[0]["obs"].any() for _ in range(400)]
    assert 0.4 < np.mean(zeroed) < 0.6
    with pytest.raises(ConfigError, match="env.pomdp.mask=velocities: .* not MountainCarContinuous-v0") as e:
        make_env(load_config("pendulum", ["env.id=MountainCarContinuous-v0", "env.pomdp.mask=velocities"]).env)
    assert "\n" not in str(e.value)


def test_cli_refuses_settings_recurrent_sac_cannot_honour(tmp_path, capsys, monkeypatch):
    from softac.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["train", "pendulum", "algo.memory=gru", "algo.compile=on", "--run-dir", "r"]) != 0
    assert capsys.readouterr().err.strip().splitlines() == [
        "error: algo.compile=on compiles the hand-written update, and recurrent nets (algo.memory=gru) take the "
        "autograd one; use algo.compile=auto or off"]
    assert not (tmp_path / "r").exists()


# --------------------------------------------------------------------------- learning
def test_lstm_sac_remembers_a_cue_that_mlp_sac_cannot(tmp_path):
    from softac.train import train

    common = ["algo.hidden_sizes=[32]", "algo.learning_starts=100", "run.total_steps=300", "run.eval_every=100000",
              "run.eval_episodes=20", "run.checkpoint_every=100000", "run.progress=false", "algo.lr_actor=1e-2",
              "algo.lr_critic=1e-2", "algo.gamma=0.9", "run.seed=0"]
    lstm = load_config("pendulum", [*common, "algo.memory=lstm", "algo.memory_hidden=16", "algo.batch_size=16",
                                    "algo.sequence_length=5"])
    mlp = load_config("pendulum", [*common, "algo.batch_size=80"])  # the same 80 transitions per update
    res_lstm = train(lstm, run_dir=tmp_path / "lstm", env=CueEnv).final_eval["return_mean"]
    res_mlp = train(mlp, run_dir=tmp_path / "mlp", env=CueEnv).final_eval["return_mean"]
    assert res_lstm > 4.0, res_lstm  # of 5
    assert res_mlp < 2.5, res_mlp    # 1 at best, plus the luck of 20 cues


# --------------------------------------------------------------------------- recurrent SAC over frames
class FlashEnv(gym.Env):
    """CueEnv seen through a camera: stacks of 2 frames of 36 x 36 (newest last, the reset's padding copies of the
    first frame); the first frame is bright for a cue of +1 and dark for -1, the later ones grey. Pixel (0, 0) counts
    the episode's steps, (0, 1) and (0, 2) are the episode's random 16-bit id, (0, 3) the env's number, so every frame
    says where it came from; episodes of an even id end terminated, odd ones truncated. The ``state`` leaf is the cue
    (privileged: for the critics). Everything is drawn from the env's ``np_random``, so a resumed run's env replays."""

    frame_stacks = ("image",)

    def __init__(self, length: int = 5, number: int = 0):
        self.length, self.number = length, number
        self.observation_space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (2, 36, 36), np.uint8),
                                                  "state": gym.spaces.Box(-1.0, 1.0, (1,), np.float32)})
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def _frame(self):
        f = np.full((36, 36), 128 + 100 * self.cue if self.t == 0 else 128, np.uint8)
        f[0, :4] = self.t, self.id // 256, self.id % 256, self.number
        return f

    def _obs(self):
        return {"image": self.stack.copy(), "state": np.array([self.cue], np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cue, self.t = float(self.np_random.choice([-1.0, 1.0])), 0
        self.id = int(self.np_random.integers(2**16))
        self.stack = np.stack([self._frame()] * 2)
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        reward = self.cue * float(np.clip(action[0], -1, 1))
        self.stack = np.stack([self.stack[1], self._frame()])
        end = self.t >= self.length
        return self._obs(), reward, end and self.id % 2 == 0, end and self.id % 2 == 1, {}


def test_frame_windows_are_the_stacks_the_env_emitted_and_each_frame_is_stored_once():
    spec = env_spec(load_config("pendulum").env, factory=FlashEnv)
    assert spec.frame_stacks == ("image",)
    settings = SequenceSettings(length=4, burn_in=1)
    # 2 envs with episodes of 1 and 3 steps: more frames per transition than the frame ring's slack, so it drops its
    # oldest transitions early, and windows must not start or reach there.
    buf = make_replay(spec, 40, 0.9, 8, n_envs=2, sequences=settings)
    # No stacks per slot: each frame once, about 1 frame per transition (a stack of 2 costs 4 in obs + next_obs).
    tiny = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (4, 1, 1), np.uint8)})
    big = SequenceReplay(1_000_000, tiny, 1, 0.9, 2, settings, frame_keys=("image",))
    assert "image" not in buf.obs and not big.obs and big.frames_per_transition <= 1.05
    envs, rng = [FlashEnv(1, 0), FlashEnv(3, 1)], np.random.default_rng(0)
    emitted, added = {}, {}  # (env, episode id, step) -> the stack the env emitted; (env, id) -> steps stored
    obs = [e.reset(seed=i)[0] for i, e in enumerate(envs)]
    for i, (e, o) in enumerate(zip(envs, obs)):
        emitted[(i, e.id, 0)] = o["image"]
    for _ in range(60):
        action = rng.uniform(-1, 1, (2, 1)).astype(np.float32)
        steps = [e.step(a) for e, a in zip(envs, action)]
        stack = lambda leaves: {k: np.stack([o[k] for o in leaves]) for k in leaves[0]}
        buf.add(stack(obs), action, np.array([s[1] for s in steps], np.float32), stack([s[0] for s in steps]),
                np.array([float(s[2]) for s in steps]))
        done = np.array([s[2] or s[3] for s in steps])
        for i, (e, s) in enumerate(zip(envs, steps)):
            assert e.t > 1 or (i, e.id) not in added  # the ids of this run's episodes are distinct
            emitted[(i, e.id, e.t)] = s[0]["image"]
            added[(i, e.id)] = e.t
        buf.end_episodes(done)
        obs = [e.reset()[0] if d else s[0] for e, s, d in zip(envs, steps, done)]
        for i, (e, d) in enumerate(zip(envs, done)):
            if d:
                emitted[(i, e.id, 0)] = obs[i]["image"]
    store = buf.frame_store
    assert len(store) < len(buf)  # the frame ring dropped transitions the plain ring still has
    start = store.index(torch.arange(len(store)))
    batch = buf.windows_at(start)
    image = batch.obs.inputs.obs["image"]  # [W, T + 1, 2, 36, 36]
    valid = buf.window_slots(start)[1]
    t_steps = settings.burn_in + settings.length
    endings = set()
    for w in range(len(start)):
        t0, hi, lo, env = (int(x) for x in image[w, 0, -1, 0, :4])
        ep = 256 * hi + lo
        n = int(valid[w].sum())
        assert valid[w, :n].all() and n == min(t_steps, added[(env, ep)] - t0)  # up to its episode's end, no further
        for k in range(n + 1):  # o_0, then s'_0 .. s'_{n-1}: the stacks the env emitted, the true final one included
            assert np.array_equal(image[w, k].numpy(), emitted[(env, ep, t0 + k)]), (w, k)
        assert not image[w, n + 1:].any()  # padding
        disc = batch.discount.reshape(len(start), -1)
        last = n - 1 - settings.burn_in
        if n < t_steps and last >= 0:  # the episode's last step: terminated (even ids) or truncated (odd)
            assert disc[w, last] == pytest.approx(0.0 if ep % 2 == 0 else 0.9)
            endings.add(ep % 2)
    assert endings == {0, 1}
    # Sampled windows start where the frame ring holds the frames: every non-padding stack is one the env emitted.
    image = buf.sample(200).obs.inputs.obs["image"]
    for w in range(len(image)):
        t0, hi, lo, env = (int(x) for x in image[w, 0, -1, 0, :4])
        for k in range(len(image[w])):
            if image[w, k].any():
                assert np.array_equal(image[w, k].numpy(), emitted[(env, 256 * hi + lo, t0 + k)]), (w, k)


def _frames_cfg(*overrides):
    return load_config("pendulum", [
        "algo.memory=lstm", "algo.memory_hidden=8", "algo.hidden_sizes=[16]", "algo.cnn_channels=[4,4,4]",
        "algo.encoder_features=8", "algo.batch_size=3", "algo.sequence_length=4", "algo.burn_in=1",
        "algo.learning_starts=12", "algo.actor_keys=[image]", "algo.critic_keys=[image,state]", "algo.image_shift=2",
        "algo.frames_centred=true", "algo.critic=quantile", "algo.n_quantiles=5", "algo.top_quantiles_to_drop=1",
        "run.total_steps=30", "run.checkpoint_every=15", "run.eval_every=100000", "run.eval_episodes=1",
        "run.log_every=100", "run.progress=false", "buffer.capacity=20", "buffer.save_with_checkpoint=true",
        *overrides])


def _assert_resumed_and_moved(full, resumed, initial) -> None:
    """The resumed run's nets equal the uninterrupted run's, and training moved them from the initial ones."""
    moved = False
    for name in ("actor", "critic", "critic_target"):
        for (k, a), b in zip(getattr(full, name).state_dict().items(), getattr(resumed, name).state_dict().values()):
            assert torch.equal(a, b), (name, k)
        moved |= any(not torch.equal(a, b) for a, b in zip(getattr(full, name).state_dict().values(),
                                                             getattr(initial, name).state_dict().values()))
    assert moved


def test_recurrent_sac_over_frames_updates_and_resumes_exactly(tmp_path):
    """An asymmetric LSTM agent (actor: frames; critics: frames and the privileged cue) with TQC critics, DrQ's shift
    and centred frames: a few updates run, and a run resumed from its checkpoint gives the same weights."""
    from softac.policy import load_learner
    from softac.train import train

    train(_frames_cfg(), run_dir=tmp_path / "full", env=FlashEnv)
    train(_frames_cfg("run.total_steps=13"), run_dir=tmp_path / "half", env=FlashEnv)  # mid-episode
    train(_frames_cfg(), resume=True, run_dir=tmp_path / "half", env=FlashEnv)
    (_, full, sf), (_, resumed, _) = load_learner(tmp_path / "full"), load_learner(tmp_path / "half")
    assert full.actor.encoder.base.keys == ("image",) and full.critic.encoder.base.keys == ("image", "state")
    initial = make_algo(_frames_cfg().algo, env_spec(_frames_cfg().env, factory=FlashEnv).observation_space, 1)
    _assert_resumed_and_moved(full, resumed, initial)
    # The deployed actor reads frames alone (not the critics' "state" leaf, whose name its memory input has).
    from softac.export import export_onnx

    info = export_onnx(tmp_path / "full")
    assert info["inputs"] == ["image", "prev_action", "state"] and info["max_abs_diff"] < 1e-4


def test_a_shared_memory_whose_encoder_the_actor_would_train_is_refused_in_one_line():
    spec = env_spec(load_config("pendulum").env, factory=FlashEnv)
    for setting, match in (("algo.actor_encoder_grad=true", "actor_encoder_grad=true with algo.memory_shared"),
                           ("algo.share_encoder=false", "share_encoder=false with algo.memory_shared")):
        cfg = _frames_cfg("algo.memory_shared=true", "algo.critic_keys=[image]", setting)
        with pytest.raises(ConfigError, match=match) as e:
            make_algo(cfg.algo, spec.observation_space, 1)
        assert "\n" not in str(e.value)


class TokenEnv(FlashEnv):
    """FlashEnv seen through a frozen ViT: each frame of the stack as 4 tokens of 6 float16 numbers (the racing
    task's ``env.racing.vit`` leaf, ``[S, T, D]``), the cue's brightness in every token of the first frame."""

    frame_stacks = ()

    def __init__(self, length: int = 5, number: int = 0):
        super().__init__(length, number)
        self.observation_space = gym.spaces.Dict({"tokens": gym.spaces.Box(-np.inf, np.inf, (2, 4, 6), np.float16),
                                                  "state": gym.spaces.Box(-1.0, 1.0, (1,), np.float32)})

    def _obs(self):
        tokens = ((self.stack[:, 8:12, 8:14].astype(np.float32) - 128) / 100).astype(np.float16)
        return {"tokens": tokens, "state": np.array([self.cue], np.float32)}


def test_recurrent_sac_over_vit_tokens_updates_and_resumes_exactly(tmp_path):
    """The DINO agent's leaf (stored float16 ViT tokens, read by a trainable head) under an LSTM: updates run, a
    resumed run gives the same weights, and the exported actor reads the tokens."""
    from softac.policy import load_learner
    from softac.train import train

    cfg = lambda *o: _frames_cfg("algo.actor_keys=[tokens]", "algo.critic_keys=[tokens,state]", "algo.image_shift=0",
                                 "algo.frames_centred=false", *o)
    train(cfg(), run_dir=tmp_path / "full", env=TokenEnv)
    train(cfg("run.total_steps=13"), run_dir=tmp_path / "half", env=TokenEnv)
    train(cfg(), resume=True, run_dir=tmp_path / "half", env=TokenEnv)
    (_, full, _), (_, resumed, _) = load_learner(tmp_path / "full"), load_learner(tmp_path / "half")
    initial = make_algo(cfg().algo, env_spec(cfg().env, factory=TokenEnv).observation_space, 1)
    _assert_resumed_and_moved(full, resumed, initial)
    from softac.export import export_onnx

    info = export_onnx(tmp_path / "full")
    assert info["inputs"][0] == "tokens" and info["max_abs_diff"] < 1e-3
