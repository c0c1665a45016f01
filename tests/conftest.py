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
