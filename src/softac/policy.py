"""Loading a trained learner (or just its deployable actor) from a run directory or checkpoint file."""

from __future__ import annotations

import torch

from softac.algos import make_algo
from softac.config import Config, ConfigError, from_dict
from softac.envs.make import env_spec
from softac.envs.spec import EnvSpec
from softac.train.checkpoint import CheckpointError, find_best, find_checkpoint, load_checkpoint


class NonFinitePolicy(CheckpointError):
    """A policy whose weights (or output) hold NaN or inf: whatever it did would be meaningless, so it is refused."""


def nonfinite_tensors(module: torch.nn.Module) -> list[str]:
    """The names of ``module``'s float parameters and buffers holding NaN or inf (one reduction each)."""
    named = (*module.named_parameters(), *module.named_buffers())
    return [name for name, t in named if t.is_floating_point() and not bool(torch.isfinite(t).all())]


def nonfinite_action(actor: torch.nn.Module, where: str) -> NonFinitePolicy:
    """The error for an action holding NaN or inf (a Gymnasium env steps on with it and returns NaN rewards),
    saying whether the actor's weights or its input caused it."""
    bad = nonfinite_tensors(actor)
    why = (f"its weights hold NaN or inf ({', '.join(bad[:3])})" if bad else
           "its weights are finite, so the observation holds NaN or inf or the network overflows on it")
    return NonFinitePolicy(f"{where}: the policy's action is NaN or inf: {why}")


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


def load_learner(run_or_file, device="cpu", best: bool = False):
    """Returns ``(cfg, algo, state)`` with the learner's weights restored from the checkpoint (``best``: from the
    run directory's ``best.pt``, whose learner has its policy's weights only: enough to act, evaluate and export).

    The networks are built from the env spec in the checkpoint: no env is opened (``state["env_spec"]``;
    :func:`run_spec` reads it as an :class:`~softac.envs.spec.EnvSpec`).
    """
    path = find_best(run_or_file) if best else find_checkpoint(run_or_file)
    state = load_checkpoint(path, device)
    try:
        cfg: Config = from_dict(state["config"])
    except ConfigError as e:
        raise CheckpointError(f"checkpoint config does not build: {e}") from None
    spec = run_spec(state, cfg)
    algo = make_algo(cfg.algo, spec.observation_space, spec.action_dim, device)
    try:
        if state.get("policy_only"):  # best.pt: the actor alone
            algo.actor.load_state_dict(state["algo"]["actor"])
        else:
            algo.load_state_dict(state["algo"])
    except (KeyError, RuntimeError) as e:
        raise CheckpointError(f"checkpoint weights do not match its config ({str(e).splitlines()[0][:120]})") from None
    bad = nonfinite_tensors(algo.actor)
    if bad:
        # Evaluating it prints `return nan`, exporting it writes a model of NaNs: refuse it here, once for all.
        raise NonFinitePolicy(f"{path}: the policy's weights hold NaN or inf "
                              f"({', '.join(bad[:3])}{', ...' if len(bad) > 3 else ''}): the run diverged; "
                              f"train it again (e.g. with a lower learning rate)")
    return cfg, algo, state
