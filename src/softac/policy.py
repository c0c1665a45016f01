"""Loading a trained learner (or just its deployable actor) from a run directory or checkpoint file."""

from __future__ import annotations

import torch

from softac.algos import make_algo
from softac.config import Config, ConfigError, from_dict
from softac.envs.make import env_spec
from softac.envs.spec import EnvSpec
from softac.train.checkpoint import CheckpointError, load_checkpoint


def actor_encoder(actor: torch.nn.Module) -> torch.nn.Module | None:
    """The encoder of a learner's actor: its own (SAC, TD3 / DDPG), its policy's (PPO, behind the observation
    normaliser) or its discretiser's (SARSA); None where it has none."""
    for owner in (actor, getattr(actor, "policy", None), getattr(actor, "discretizer", None)):
        encoder = getattr(owner, "encoder", None)
        if encoder is not None:
            return encoder
    return None


def run_spec(state: dict, cfg: Config) -> EnvSpec:
    """The env spec a checkpoint keeps; a checkpoint written before specs were kept gets its env probed."""
    if state.get("env_spec") is not None:
        try:
            return EnvSpec.from_state(state["env_spec"])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"checkpoint env spec is unreadable ({type(e).__name__}: {e})") from None
    return env_spec(cfg.env)


def load_learner(run_or_file, device="cpu"):
    """Returns ``(cfg, algo, state)`` with the learner's weights restored from the checkpoint.

    The networks are built from the env spec in the checkpoint: no env is opened (``state["env_spec"]``;
    :func:`run_spec` reads it as an :class:`~softac.envs.spec.EnvSpec`).
    """
    state = load_checkpoint(run_or_file, device)
    try:
        cfg: Config = from_dict(state["config"])
    except ConfigError as e:
        raise CheckpointError(f"checkpoint config does not build: {e}") from None
    spec = run_spec(state, cfg)
    algo = make_algo(cfg.algo, spec.observation_space, spec.action_dim, device)
    try:
        algo.load_state_dict(state["algo"])
    except (KeyError, RuntimeError) as e:
        raise CheckpointError(f"checkpoint weights do not match its config ({str(e).splitlines()[0][:120]})") from None
    return cfg, algo, state
