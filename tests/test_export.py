"""Deployment: the exported actor runs on ``image`` alone (no critic, no privileged state); pictures."""

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from softac.cli import main
from softac.config import load_config
from softac.train.loop import train

TINY = ["env.kwargs.size=40", "env.kwargs.max_frames=40", "run.total_steps=40", "algo.learning_starts=20",
        "algo.batch_size=4", "algo.hidden_sizes=[16]", "algo.cnn_channels=[4,8,8]", "algo.encoder_features=8",
        "run.eval_every=40", "run.eval_episodes=1", "run.progress=false", "run.checkpoint_every=40"]


@pytest.fixture(scope="module")
def cnn_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("asym")
    train(load_config("racing-asymmetric", TINY), run_dir=run, force=True)
    return run


@pytest.fixture(scope="module")
def dino_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("dino")
    cfg = load_config("racing-dino-asymmetric", TINY + ["env.kwargs.vit_arch=tiny", "env.kwargs.size=32"])
    train(cfg, run_dir=run, force=True)
    return run


def _initializer_count(path) -> int:
    return sum(int(np.prod(t.dims)) for t in onnx.load(str(path)).graph.initializer)


def test_exported_actor_runs_on_image_alone_and_matches_pytorch(cnn_run, capsys):
    from softac.policy import load_learner

    assert main(["export", str(cnn_run)]) == 0
    assert "inputs image;" in capsys.readouterr().out
    session = ort.InferenceSession(str(cnn_run / "actor.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["image"]  # no privileged state
    _, algo, _ = load_learner(cnn_run)
    critic = sum(p.numel() for p in algo.critic.parameters() if id(p) not in {id(q) for q in algo.actor.parameters()})
    actor = sum(p.numel() for p in algo.actor.parameters())
    # Only the actor's weights (with its shared CNN) are in the graph: no critic.
    assert actor <= _initializer_count(cnn_run / "actor.onnx") < actor + critic
    image = np.random.default_rng(0).integers(0, 256, (5, 4, 40, 40), dtype=np.uint8)
    action, normalized = session.run(None, {"image": image})
    from softac.nets.cnn import set_compute_dtype

    set_compute_dtype(algo.actor, None)  # the exported CNN runs in fp32 whatever the run trained in
    with torch.no_grad():  # the deployed policy: tanh(mu) of the plain fp32 layers
        want = algo.actor.act({"image": torch.as_tensor(image)}, deterministic=True)
    assert np.allclose(normalized, want.numpy(), atol=1e-5)
    # Env units: steer in [-1, 1], gas and brake in [0, 1].
    assert np.allclose(action[:, 0], normalized[:, 0], atol=1e-6)
    assert np.allclose(action[:, 1:], (normalized[:, 1:] + 1) / 2, atol=1e-6)


def test_exported_dino_actor_takes_frames_and_holds_the_backbone(dino_run):
    from softac.export import export_onnx

    info = export_onnx(dino_run)
    assert info["inputs"] == ["image"] and info["max_abs_diff"] < 1e-4
    session = ort.InferenceSession(info["path"], providers=["CPUExecutionProvider"])
    image = np.random.default_rng(1).integers(0, 256, (2, 4, 32, 32), dtype=np.uint8)
    assert session.run(["action"], {"image": image})[0].shape == (2, 3)
    # On the env's frames the exported graph acts as the trained actor does on the features the env stored.
    from softac.envs import make_env
    from softac.policy import load_learner

    cfg, algo, _ = load_learner(dino_run)
    env = make_env(cfg.env)
    obs, _ = env.reset(seed=5)
    env.close()
    with torch.no_grad():
        mean, _ = algo.actor({"features": torch.as_tensor(obs["features"])[None]})
    normalized = session.run(["action_normalized"], {"image": obs["image"][None]})[0]
    assert np.allclose(normalized, torch.tanh(mean).numpy(), atol=2e-3)


def test_inspect_writes_feature_and_attention_pictures(cnn_run, dino_run, capsys):
    from PIL import Image

    assert main(["inspect", str(cnn_run), "--frames", "2"]) == 0
    assert main(["inspect", str(dino_run), "--frames", "1"]) == 0
    pngs = sorted((cnn_run / "inspect").glob("*.png")) + sorted((dino_run / "inspect").glob("*.png"))
    assert len(pngs) == 3
    for p in pngs:
        assert Image.open(p).size[0] > 200
    with pytest.raises(SystemExit) as refused:  # argparse's usage error, before the run is opened
        main(["inspect", str(cnn_run), "--frames", "0"])
    assert refused.value.code == 2


STATE_TINY = ["run.total_steps=60", "run.eval_every=60", "run.eval_episodes=1", "run.progress=false",
              "run.checkpoint_every=60"]
LEARNERS = {
    "sac": ["algo.learning_starts=20", "algo.batch_size=8", "algo.hidden_sizes=[16]"],
    "td3": ["algo=td3", "algo.learning_starts=20", "algo.batch_size=8", "algo.hidden_sizes=[16]"],
    "ppo": ["algo=ppo", "algo.n_steps=20", "algo.batch_size=10", "algo.hidden_sizes=[16]"],
    "sarsa": ["algo=sarsa", "algo.bins=3", "algo.action_bins=3"],
}


@pytest.mark.parametrize("learner", sorted(LEARNERS))
def test_every_learner_exports_its_deterministic_actor(learner, tmp_path):
    """SAC's tanh(mu), TD3's mu(s), PPO's normalised mean and SARSA's greedy control, each as the trained
    actor computes it, from the observation alone."""
    from softac.policy import load_learner

    train(load_config("pendulum", LEARNERS[learner] + STATE_TINY), run_dir=tmp_path, force=True)
    assert main(["export", str(tmp_path)]) == 0
    session = ort.InferenceSession(str(tmp_path / "actor.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["obs"]
    obs = np.random.default_rng(0).uniform(-1, 1, (6, 3)).astype(np.float32)
    _, normalized = session.run(None, {"obs": obs})
    _, algo, _ = load_learner(tmp_path)
    with torch.no_grad():
        want = algo.actor.act({"obs": torch.as_tensor(obs)}, deterministic=True).numpy()
    assert np.allclose(normalized, want, atol=1e-5)
    # A state-vector actor has no image to picture: one line says so.
    assert main(["inspect", str(tmp_path), "--frames", "1"]) == 2
