import os

import pytest
import torch

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
torch.set_num_threads(1)


@pytest.fixture
def tiny_cfg():
    """A Pendulum config small enough to train in a couple of seconds."""
    from softac.config import load_config

    def make(*overrides):
        return load_config("pendulum", ["algo.hidden_sizes=[32,32]", "algo.batch_size=32", "algo.learning_starts=200",
                                        "run.total_steps=600", "run.eval_every=100000", "run.eval_episodes=1",
                                        "run.checkpoint_every=300", "run.log_every=100", "run.progress=false",
                                        "buffer.capacity=10000", *overrides])
    return make


@pytest.fixture
def straight_and_resumed(tmp_path):
    """Train ``make(...)`` straight to ``total`` steps, and to ``half`` then resumed to ``total``.

    Returns ``((results, algo, state) of the straight run, (results, algo, state) of the resumed one)``.
    """
    from softac.policy import load_learner
    from softac.train import train

    def run(make, total: int = 600, half: int = 300):
        straight = train(make(f"run.total_steps={total}"), run_dir=tmp_path / "straight")
        train(make(f"run.total_steps={half}"), run_dir=tmp_path / "resumed")
        resumed = train(make(f"run.total_steps={total}"), resume=True, run_dir=tmp_path / "resumed")
        return ((straight, *load_learner(tmp_path / "straight")[1:]), (resumed, *load_learner(tmp_path / "resumed")[1:]))
    return run
