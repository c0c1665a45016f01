"""Report 000's agents by observation keys: symmetric, asymmetric, state-only; the shared encoder's gradients."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import softac  # noqa: F401
from softac.algos.sac import SACLearner
from softac.buffers.frames import FrameReplayBuffer
from softac.config import SACConfig, load_config
from softac.envs import make_env
from softac.nets.cnn import NatureCNN
from softac.nets.encoders import Detached, FlatEncoder, LeafEncoder


@pytest.fixture(scope="module")
def space():
    env = make_env(load_config("racing-asymmetric", ["env.kwargs.size=40"]).env)
    s = env.observation_space
    env.close()
    return s


def _batch(space, n=8, seed=0):
    g = torch.Generator().manual_seed(seed)

    def obs():
        return {"image": torch.randint(0, 256, (n, *space["image"].shape), generator=g, dtype=torch.uint8),
                "state": torch.randn((n, *space["state"].shape), generator=g)}

    from softac.buffers import Batch
    return Batch(obs(), torch.rand((n, 3), generator=g) * 2 - 1, torch.randn(n, generator=g), obs(),
                 torch.full((n,), 0.99))


def _sac(space, **kw):
    torch.manual_seed(0)
    cfg = SACConfig(hidden_sizes=(32,), encoder_features=16, cnn_channels=(4, 8, 8), precision="fp32", **kw)
    return SACLearner(cfg, space, 3)


def test_asymmetric_routing_is_keys_only(space):
    algo = _sac(space, actor_keys=("image",), critic_keys=("image", "state"))
    actor_enc, critic_enc = algo.actor.encoder, algo.critic.encoder
    assert isinstance(actor_enc, LeafEncoder) and actor_enc.keys == ("image",)
    assert critic_enc.keys == ("image", "state")
    assert critic_enc.out_dim == 16 + space["state"].shape[0]
    # One CNN: the critic's, read by the actor without gradients (report 000 §3.3's shared module).
    assert isinstance(actor_enc.leaf["image"], Detached) and actor_enc.leaf["image"].module is critic_enc.leaf["image"]
    cnn_ids = {id(p) for p in critic_enc.leaf["image"].parameters()}
    assert not cnn_ids & {id(p) for g in algo.actor_opt.param_groups for p in g["params"]}
    # The actor runs on the image leaf alone.
    act = algo.act({"image": torch.zeros((1, *space["image"].shape), dtype=torch.uint8)}, deterministic=True)
    assert act.shape == (1, 3)


def test_symmetric_and_state_only(space):
    sym = _sac(space, actor_keys=("image", "state"), critic_keys=("image", "state"))
    assert sym.actor.encoder.leaf["image"].module is sym.critic.encoder.leaf["image"]
    state = _sac(space, actor_keys=("state",), critic_keys=("state",))
    assert isinstance(state.actor.encoder, FlatEncoder) and isinstance(state.critic.encoder, FlatEncoder)
    own = _sac(space, actor_keys=("image",), critic_keys=("image", "state"), share_encoder=False)
    assert isinstance(own.actor.encoder.leaf["image"], NatureCNN)
    assert own.actor.encoder.leaf["image"] is not own.critic.encoder.leaf["image"]


@pytest.mark.parametrize("actor_grad", [False, True])
def test_who_trains_the_shared_encoder(space, actor_grad):
    algo = _sac(space, actor_keys=("image",), critic_keys=("image", "state"), actor_encoder_grad=actor_grad)
    cnn = algo.critic.encoder.leaf["image"]
    before = [p.detach().clone() for p in cnn.parameters()]
    algo.update(_batch(space))
    assert any(not torch.equal(a, p) for a, p in zip(before, cnn.parameters()))  # the critic trained it
    # The actor loss alone: gradients reach the CNN only with actor_encoder_grad.
    cnn.zero_grad(set_to_none=True)
    obs = _batch(space, seed=1).obs
    action, log_prob = algo.actor.sample(obs)
    (log_prob.mean() - algo.critic(obs, action).mean()).backward()
    grads = [p.grad for p in cnn.parameters()]
    if actor_grad:
        assert all(g is not None and g.abs().sum() > 0 for g in grads)
        assert {id(p) for p in cnn.parameters()} <= {id(p) for g in algo.actor_opt.param_groups for p in g["params"]}
    else:
        # (the critic's own forward in this loss gives the CNN gradients; the actor's branch gives none)
        algo.critic.zero_grad(set_to_none=True)
        algo.actor.sample(obs)[1].mean().backward()
        assert all(p.grad is None for p in cnn.parameters())


def test_checkpoint_round_trip_keeps_the_shared_encoder_shared(space):
    a = _sac(space, actor_keys=("image",), critic_keys=("image", "state"))
    a.update(_batch(space))
    b = _sac(space, actor_keys=("image",), critic_keys=("image", "state"))
    b.load_state_dict(a.state_dict())
    obs = {"image": _batch(space).obs["image"][:2]}
    assert torch.equal(a.act(obs, True), b.act(obs, True))
    assert b.actor.encoder.leaf["image"].module is b.critic.encoder.leaf["image"]


def test_training_from_pixels_runs_with_the_frame_buffer(tmp_path):
    from softac.train.loop import Trainer
    from softac.log import RunLogger

    cfg = load_config("racing-asymmetric", [
        "env.kwargs.size=40", "run.total_steps=120", "algo.learning_starts=60", "algo.batch_size=8",
        "algo.hidden_sizes=[32]", "algo.cnn_channels=[4,8,8]", "algo.encoder_features=16", "run.eval_every=120",
        "run.eval_episodes=1", "run.progress=false", "run.checkpoint_every=1000", "env.kwargs.max_frames=80"])
    trainer = Trainer(cfg, tmp_path)
    assert isinstance(trainer.buffer, FrameReplayBuffer)
    log = RunLogger(tmp_path)
    try:
        res = trainer.run(log)
    finally:
        log.close()
        trainer.close()
    assert res.steps == 120 and trainer.updates > 0 and len(trainer.buffer) == 120
    assert np.isfinite(res.final_eval["return_mean"])


def test_bf16_precision_runs_the_cnn_in_bf16_with_fp32_masters(space):
    """precision=bf16: the convolutions in bf16 (autocast), features within bf16 rounding of fp32, and every
    parameter, gradient and optimizer state still float32; fp32 keeps the CNN in float32."""
    ref = _sac(space)
    torch.manual_seed(0)
    fast = SACLearner(SACConfig(hidden_sizes=(32,), encoder_features=16, cnn_channels=(4, 8, 8), precision="bf16"),
                      space, 3)
    fast.load_state_dict(ref.state_dict())
    cnns = [m for m in fast.critic.modules() if isinstance(m, NatureCNN)]
    assert cnns and all(m.compute_dtype == torch.bfloat16 for m in cnns)
    assert all(m.compute_dtype is None for m in ref.critic.modules() if isinstance(m, NatureCNN))
    batch = _batch(space)
    f_ref, f_fast = ref.critic.encoder(batch.obs), fast.critic.encoder(batch.obs)
    assert f_fast.dtype == torch.float32
    torch.testing.assert_close(f_fast, f_ref, rtol=0.05, atol=0.05)
    fast.update(batch)
    for p in fast.critic.parameters():
        assert p.dtype == torch.float32 and (p.grad is None or p.grad.dtype == torch.float32)
    assert all(t.dtype == torch.float32 for s in fast.critic_opt.state.values() for t in s.values())


@pytest.mark.parametrize("keys, grad", [(("image",), False), (("image", "state"), False), (("image",), True)])
def test_the_actor_step_encodes_s_once_for_pi_and_q(space, monkeypatch, keys, grad):
    """After the critics' step pi(.|s) and Q(s, a~) read the shared CNN's features of s once (it is read
    detached), and the update is the one that encodes s twice; an actor that trains the CNN keeps both passes."""

    def run(reuse: bool):
        algo = _sac(space, actor_keys=keys, critic_keys=("image", "state"), actor_encoder_grad=grad)
        cnn = algo.critic.encoder.leaf["image"]
        calls = []
        cnn.register_forward_hook(lambda *a: calls.append(1))
        if not reuse:  # no leaf is passed on: pi(.|s) and Q(s, a~) each run the CNN
            monkeypatch.setattr(algo, "_reused_leaves", ())
        torch.manual_seed(1)
        for seed in range(3):
            algo.update(_batch(space, seed=seed))
        monkeypatch.undo()
        return algo, len(calls) // 3

    (fast, passes), (ref, ref_passes) = run(True), run(False)
    assert (passes, ref_passes) == ((4, 4) if grad else (3, 4))
    for a, b in ((fast.actor, ref.actor), (fast.critic, ref.critic), (fast.critic_target, ref.critic_target)):
        for (name, p), q in zip(a.state_dict().items(), b.state_dict().values()):
            assert torch.equal(p, q), name


def test_image_shift_moves_each_stack_by_its_own_offset_with_edges_repeated():
    """algo.image_shift (DrQ): each sampled stack is a copy of itself moved by (dy, dx) in [-pad, pad]^2, its edge
    pixels repeated, layout kept; 0 leaves the update as it was."""
    from softac.nets.cnn import random_shift

    torch.manual_seed(0)
    x = torch.randint(0, 256, (64, 4, 16, 16), dtype=torch.uint8).contiguous(memory_format=torch.channels_last)
    out = random_shift(x, 2)
    assert out.shape == x.shape and out.dtype == torch.uint8
    assert out.is_contiguous(memory_format=torch.channels_last)
    idx = torch.arange(16)
    seen = set()
    for b in range(64):
        match = [(dy, dx) for dy in range(-2, 3) for dx in range(-2, 3)
                 if torch.equal(out[b], x[b][:, (idx + dy).clamp(0, 15)][:, :, (idx + dx).clamp(0, 15)])]
        assert len(match) == 1
        seen.add(match[0])
    assert len(seen) > 10  # offsets drawn per stack, not one for the batch


def test_a_sac_update_with_image_shift_trains_from_shifted_frames():
    from softac.algos.sac import SACLearner, _shifted
    from softac.buffers import Batch
    from softac.config import SACConfig

    space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (4, 40, 40), np.uint8),
                             "state": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)})
    obs = lambda: {"image": torch.randint(0, 256, (8, 4, 40, 40), dtype=torch.uint8), "state": torch.randn(8, 3)}
    batch = Batch(obs(), torch.rand(8, 3) * 2 - 1, torch.randn(8), obs(), torch.full((8,), 0.99))
    torch.manual_seed(1)
    shifted = _shifted(batch, 4)
    assert torch.equal(shifted.obs["state"], batch.obs["state"]) and not torch.equal(shifted.obs["image"], batch.obs["image"])
    assert not torch.equal(shifted.next_obs["image"], batch.next_obs["image"])
    algo = SACLearner(SACConfig(actor_keys=("image",), critic_keys=("image", "state"), hidden_sizes=(16,),
                                encoder_features=8, cnn_channels=(4, 8, 8), precision="fp32", image_shift=4), space, 3)
    before = [p.clone() for p in algo.critic.parameters()]
    metrics = algo.update(batch)
    assert torch.isfinite(metrics["loss_q"]) and any(not torch.equal(a, b) for a, b in zip(before, algo.critic.parameters()))


def test_image_shift_or_centring_without_image_leaves_is_refused_in_one_line():
    from softac.config import ConfigError

    space = gym.spaces.Dict({"features": gym.spaces.Box(-np.inf, np.inf, (4, 5, 8), np.float16),
                             "state": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)})
    with pytest.raises(ConfigError, match="image_shift=4 shifts image frame stacks, and the critics read none"):
        SACLearner(SACConfig(actor_keys=("features",), critic_keys=("features", "state"), image_shift=4), space, 3)
    with pytest.raises(ConfigError, match="frames_centred=true centres the frames a CNN reads, and no network reads"):
        SACLearner(SACConfig(actor_keys=("features",), critic_keys=("features", "state"), frames_centred=True), space,
                   3)


def test_a_refused_new_run_leaves_no_folder_behind(tmp_path):
    """A setting refused when the learner is built: no run folder, nor the env id's folder above it."""
    from softac.config import ConfigError
    from softac.train import train

    (tmp_path / "keep").mkdir()  # the user's own folders stay
    cfg = load_config("racing-dino-asymmetric", ["algo.image_shift=4", "env.kwargs.vit_arch=tiny",
                                                 f"run.out_dir={tmp_path}"])
    with pytest.raises(ConfigError, match="image_shift"):
        train(cfg)
    assert [p.name for p in tmp_path.iterdir()] == ["keep"]


@pytest.mark.parametrize("dtype", [None, torch.bfloat16])
def test_centred_frames_match_a_cnn_on_x_minus_half_in_outputs_and_gradients(dtype):
    """algo.frames_centred: the first convolution's bias b - 0.5 * sum(w) makes conv(x) equal conv(x - 0.5), with the
    same weight gradients as a CNN fed x - 0.5 (the centred input's learning dynamics, not only its outputs)."""
    torch.manual_seed(0)
    centred = NatureCNN(4, 40, 16, (4, 8, 8), centred=True)
    plain = NatureCNN(4, 40, 16, (4, 8, 8))
    plain.load_state_dict(centred.state_dict())
    centred.compute_dtype = plain.compute_dtype = dtype
    x = torch.randint(0, 256, (6, 4, 40, 40), dtype=torch.uint8)
    from softac.nets.cnn import frames_to_float
    ref = plain.project(plain._convs(frames_to_float(x) - 0.5).flatten(1))
    out = centred(x)
    tol = 1e-5 if dtype is None else 3e-2
    assert torch.allclose(out, ref, atol=tol)
    out.square().sum().backward()
    ref.square().sum().backward()
    for a, b in zip(centred.parameters(), plain.parameters()):
        assert torch.allclose(a.grad, b.grad, atol=tol * 10, rtol=tol), (a.shape, (a.grad - b.grad).abs().max())
    # feature maps (softac inspect) read the centred frames too
    assert torch.allclose(centred.feature_maps(x)[0], plain.feature_maps(frames_to_float(x) - 0.5)[0], atol=1e-5)
    # the setting reaches the CNN from the config, and is off by default (older runs keep their inputs)
    space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (4, 40, 40), np.uint8),
                             "state": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)})
    cnns = lambda algo: [m for m in algo.critic.modules() if isinstance(m, NatureCNN)]
    assert all(m.centred for m in cnns(_sac(space, frames_centred=True))) and cnns(_sac(space, frames_centred=True))
    assert not any(m.centred for m in cnns(_sac(space)))


def _racing_bench():
    """bench/report000_racing.py as a module (bench/ is not a package)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "report000_racing", Path(__file__).parent.parent / "bench" / "report000_racing.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_a_finished_run_kept_without_its_checkpoint_keeps_its_carracing_score(tmp_path):
    # results/ tracks a finished run's logs, not its checkpoint: the experiment's table then reads the score the run
    # was given at its last step, and ignores one left from an earlier point of the run.
    import json
    import os
    import time

    bench = _racing_bench()
    run = tmp_path / "asymmetric" / "seed0"
    run.mkdir(parents=True)
    (run / "eval.csv").write_text("step,return_mean\n10,1.0\n20,2.0\n")
    assert bench.stored_score(run) is None
    score = {"step": 20, "return_mean": 850.0, "returns": [800.0, 900.0]}
    (run / bench.SCORE_FILE).write_text(json.dumps(score))
    assert bench.stored_score(run) == score
    (run / bench.SCORE_FILE).write_text(json.dumps({**score, "step": 10}))
    assert bench.stored_score(run) is None
    # a run stopped by a signal was scored at its checkpoint's step, past its last evaluation: kept, until its logs
    # show it trained on, or a newer checkpoint is beside it
    (run / "train.csv").write_text("step,q\n20,1.0\n24,1.0\n")
    (run / bench.SCORE_FILE).write_text(json.dumps({**score, "step": 25}))
    assert bench.stored_score(run)["step"] == 25
    (run / "checkpoint.pt").write_bytes(b"")
    os.utime(run / "checkpoint.pt", (time.time() + 5, time.time() + 5))
    assert bench.stored_score(run) is None
    (run / "checkpoint.pt").unlink()
    (run / "train.csv").write_text("step,q\n20,1.0\n26,1.0\n")
    assert bench.stored_score(run) is None
    # the per-run section of carracing.md reads the same run's logs: tracks, eval curve with its Q, late Q range
    from types import SimpleNamespace
    (run / "eval.csv").write_text("step,return_mean,carracing_score\n10,1.0,5.0\n20,2.0,7.0\n")
    (run / "train.csv").write_text("step,q,loss_q\n10,3.0,0.5\n20,4.0,0.25\n")
    lines = bench.per_run({"asymmetric": ([SimpleNamespace(run_dir=run, seed=0)], [score])}, since=20)
    assert lines[3] == ("- asymmetric seed 0: tracks 800.0, 900.0; last 5 evaluations 1.5; from 0k steps Q 4.0-4.0, "
                        "loss_q 0.25-0.25")
    assert "| return / score | 1.0 / 5 | 2.0 / 7 |" in lines[7] and "| Q | 3.0 | 4.0 |" in lines[8]
    # a run whose checkpoint and score are both gone is still listed with its curve
    lines = bench.per_run({}, since=20, unscored={"asymmetric": [SimpleNamespace(run_dir=run, seed=0)]})
    assert lines[3].startswith("- asymmetric seed 0: not scored") and "| Q | 3.0 | 4.0 |" in lines[8]


def test_the_equal_steps_goal_is_per_seed_over_the_last_evaluations_both_reached():
    bench = _racing_bench()
    steps = range(10, 110, 10)
    curves = {("a", 0): {k: 90.0 for k in steps}, ("b", 0): {k: 100.0 for k in steps},
              # seed 1: b ran on to 120 (ignored: a stopped at 100); a's last 5 up to 100 average 40, b's 100
              ("a", 1): {**{k: 200.0 for k in steps}, **{k: 40.0 for k in range(60, 110, 10)}},
              ("b", 1): {k: 100.0 for k in range(10, 130, 10)}}
    step, ra, rb, per_seed = bench.equal_steps_ratio(curves, "a", "b", [0, 1])
    assert step == 100 and ra == pytest.approx(65.0) and rb == pytest.approx(100.0)
    assert per_seed == pytest.approx({0: 0.9, 1: 0.4})


def test_state_prediction_loss_is_half_the_squared_error_per_sample():
    from softac.losses.sac import state_prediction_loss

    pred = torch.tensor([[1.0, 2.0], [0.0, 0.0]])
    state = torch.tensor([[0.0, 0.0], [3.0, 0.0]])
    # 1/2 (1 + 4) and 1/2 (9), averaged over the batch
    assert state_prediction_loss(pred, state).item() == pytest.approx((2.5 + 4.5) / 2)


@pytest.mark.parametrize("actor_update", ["after_critic", "simultaneous"])
def test_state_prediction_trains_the_shared_cnn_to_carry_the_privileged_state(space, actor_update):
    """algo.state_prediction: a linear decoder from the shared CNN's features to the critics' own vector leaves,
    stepped with the critics; its error falls on a batch whose state the frames determine."""
    algo = _sac(space, actor_keys=("image",), critic_keys=("image", "state"), state_prediction=1.0,
                actor_update=actor_update, lr_critic=1e-3)
    dec, cnn = algo.state_decoder, algo.critic.encoder.leaf["image"]
    assert dec.image_keys == ("image",) and dec.state_keys == ("state",)
    opt_params = {id(p) for g in algo.critic_opt.param_groups for p in g["params"]}
    assert {id(p) for p in dec.parameters()} <= opt_params
    batch = _batch(space, n=16)
    # a state the frames determine: each sample's mean brightness, in every component
    batch.obs["state"][:] = batch.obs["image"].float().mean((1, 2, 3), keepdim=False)[:, None] / 255.0

    def error():
        from softac.nets.cnn import frames_to_float
        with torch.no_grad():
            feats = {"image": cnn(frames_to_float(batch.obs["image"]))}
            return (dec(feats) - dec.target(batch.obs)).pow(2).mean().item()

    first = error()
    for _ in range(30):
        metrics = algo.update(batch)
    assert "loss_state" in metrics and torch.isfinite(metrics["loss_state"])
    assert error() < 0.5 * first
    # the decoder goes with the checkpoint
    other = _sac(space, actor_keys=("image",), critic_keys=("image", "state"), state_prediction=1.0)
    other.load_state_dict(algo.state_dict())
    assert all(torch.equal(a, b) for a, b in zip(dec.parameters(), other.state_decoder.parameters()))


@pytest.mark.parametrize("actor_update", ["after_critic", "simultaneous"])
def test_the_observation_critic_trains_the_shared_cnn_from_the_frames_alone(space, actor_update):
    """algo.observation_critic: critics of the image leaf alone on the critics' own CNN, stepped with them toward
    y_o from their own Polyak target (which reads the critics' target CNN); the actor still maximises the
    privileged critics' Q."""
    algo = _sac(space, actor_keys=("image",), critic_keys=("image", "state"), observation_critic=1.0,
                actor_update=actor_update, lr_critic=1e-3)
    obs_critic, cnn = algo.observation_critic, algo.critic.encoder.leaf["image"]
    assert obs_critic.encoder.keys == ("image",) and obs_critic.encoder.leaf["image"] is cnn
    assert algo.observation_critic_target.encoder.leaf["image"] is algo.critic_target.encoder.leaf["image"]
    opt_params = {id(p) for g in algo.critic_opt.param_groups for p in g["params"]}
    assert {id(p) for p in obs_critic.parameters()} <= opt_params
    assert len(opt_params) == len([*algo.critic_opt.param_groups[0]["params"]])  # the CNN once
    batch = _batch(space, n=16)
    # a reward the frames determine (each sample's mean brightness), and no future: y_o = r
    batch.reward[:] = batch.obs["image"].float().mean((1, 2, 3)) / 64.0
    batch.discount[:] = 0.0

    def error():
        with torch.no_grad():
            from softac.nets.cnn import frames_to_float
            obs = {**batch.obs, "image": frames_to_float(batch.obs["image"])}
            return (obs_critic(obs, batch.action) - batch.reward).pow(2).mean().item()

    first = error()
    target_head = [p.detach().clone() for p in algo.observation_critic_target.net.parameters()]
    for _ in range(40):
        metrics = algo.update(batch)
    assert "loss_q_observation" in metrics and torch.isfinite(metrics["loss_q_observation"])
    assert error() < 0.5 * first
    # its target follows by Polyak
    assert not all(torch.equal(a, b) for a, b in zip(target_head, algo.observation_critic_target.net.parameters()))
    # it goes with the checkpoint, and a checkpoint without it does not load
    other = _sac(space, actor_keys=("image",), critic_keys=("image", "state"), observation_critic=1.0)
    other.load_state_dict(algo.state_dict())
    assert all(torch.equal(a, b) for a, b in zip(obs_critic.parameters(), other.observation_critic.parameters()))
    assert all(torch.equal(a, b) for a, b in zip(algo.observation_critic_target.parameters(),
                                                  other.observation_critic_target.parameters()))
    plain = _sac(space, actor_keys=("image",), critic_keys=("image", "state"))
    from softac.config import ConfigError
    with pytest.raises(ConfigError, match="observation_critic=0"):
        other.load_state_dict(plain.state_dict())
    with pytest.raises(ConfigError, match="share_encoder=true"):
        _sac(space, actor_keys=("image",), critic_keys=("image", "state"), observation_critic=1.0, share_encoder=False)
    with pytest.raises(ConfigError, match="there are none"):
        _sac(space, actor_keys=("image", "state"), critic_keys=("image", "state"), observation_critic=1.0)


def test_the_observation_critic_changes_what_the_shared_cnn_learns(space):
    """The same seed and batch with lambda_o = 1 and 0: the CNN's update differs, so y_o's gradient reaches it."""
    batch = _batch(space, n=16)
    cnns = []
    for weight in (0.0, 1.0):
        algo = _sac(space, actor_keys=("image",), critic_keys=("image", "state"), observation_critic=weight)
        torch.manual_seed(1)
        algo.update(batch)
        cnns.append([p.detach().clone() for p in algo.critic.encoder.leaf["image"].parameters()])
    assert not all(torch.allclose(a, b) for a, b in zip(*cnns))


def test_state_prediction_without_a_shared_image_leaf_or_a_privileged_leaf_is_one_line(space):
    from softac.config import ConfigError

    with pytest.raises(ConfigError, match="share_encoder=true"):
        _sac(space, actor_keys=("image",), critic_keys=("image", "state"), state_prediction=1.0, share_encoder=False)
    with pytest.raises(ConfigError, match="there are none"):
        _sac(space, actor_keys=("image", "state"), critic_keys=("image", "state"), state_prediction=1.0)
    # a checkpoint of an agent without the decoder does not load into one with it
    plain = _sac(space, actor_keys=("image",), critic_keys=("image", "state"))
    with pytest.raises(ConfigError, match="state_prediction=0"):
        _sac(space, actor_keys=("image",), critic_keys=("image", "state"),
             state_prediction=1.0).load_state_dict(plain.state_dict())
