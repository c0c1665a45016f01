"""Loading a trained learner (or just its deployable actor) from a run directory or checkpoint file."""

from __future__ import annotations

import numpy as np
import torch

from softac.algos import make_algo
from softac.config import Config, ConfigError, from_dict
from softac.envs import make_env
from softac.train.checkpoint import CheckpointError, load_checkpoint


def actor_encoder(actor: torch.nn.Module) -> torch.nn.Module | None:
    """The encoder of a learner's actor: its own (SAC, TD3 / DDPG), its policy's (PPO, behind the observation
    normaliser) or its discretiser's (SARSA); None where it has none."""
    for owner in (actor, getattr(actor, "policy", None), getattr(actor, "discretizer", None)):
        encoder = getattr(owner, "encoder", None)
        if encoder is not None:
            return encoder
    return None


def load_learner(run_or_file, device="cpu"):
    """Returns ``(cfg, algo, state)`` with the learner's weights restored from the checkpoint."""
    state = load_checkpoint(run_or_file, device)
    try:
        cfg: Config = from_dict(state["config"])
    except ConfigError as e:
        raise CheckpointError(f"checkpoint config does not build: {e}") from None
    env = make_env(cfg.env)
    space, action_dim = env.observation_space, int(np.prod(env.action_space.shape))
    env.close()
    algo = make_algo(cfg.algo, space, action_dim, device)
    try:
        algo.load_state_dict(state["algo"])
    except (KeyError, RuntimeError) as e:
        raise CheckpointError(f"checkpoint weights do not match its config ({str(e).splitlines()[0][:120]})") from None
    return cfg, algo, state
