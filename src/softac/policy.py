"""Loading a trained learner (or just its deployable actor) from a run directory or checkpoint file."""

from __future__ import annotations

import torch

from softac.algos import make_algo
from softac.config import Config, ConfigError, from_dict
from softac.envs.make import env_spec
from softac.envs.spec import EnvSpec
# (re-exported: they were defined here, and evaluation and videos refuse a non-finite policy too)
from softac.nonfinite import NonFinitePolicy, nonfinite_action, nonfinite_tensors  # noqa: F401
from softac.train.checkpoint import CheckpointError, find_best, find_checkpoint, load_checkpoint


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
        if state.get("policy_only") or "snapshot" in state:  # best.pt, a policy file: the actor alone; a
            algo.actor.load_state_dict(state["algo"]["actor"])  # snapshot: the actor is all that acting needs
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


# What a test of a policy may change beside its family's keys (softac.envs.tasks.TaskFamily.test_keys): settings
# that keep the observation and action spaces the networks were built for (every override is still checked
# against the run's saved spec); named in the refusals.
TEST_KEYS_ANY = ("env.max_episode_steps", "env.kwargs", "env.pomdp.flicker_p", "env.pomdp.noise_std")


RUN_SETTINGS = ("run.threads", "run.device", "run.progress", "run.flush_denormal")
"""Run settings a test of a policy (``softac eval``, ``video``, ``export``, a comparison's tests) may give: they
change how it runs, not the policy or the env."""


def _override_key(item) -> str:
    return (item.split("=", 1)[0] if isinstance(item, str) else item[0]).strip()


def split_run_settings(overrides) -> tuple:
    """``(run, other overrides)``: the :data:`RUN_SETTINGS` among ``overrides`` applied to the default run
    settings and checked (a bad value or an unusable device is a one-line error), and the overrides left."""
    from softac.config import apply_overrides
    from softac.device import check_device

    given = [item for item in overrides if _override_key(item) in RUN_SETTINGS]
    rest = [item for item in overrides if _override_key(item) not in RUN_SETTINGS]
    run = from_dict(apply_overrides({}, given)).run
    if any(_override_key(item) == "run.device" for item in given):
        check_device(run.device)
    return run, rest


def use_run_settings(run) -> None:
    """Apply what of ``run`` holds for the whole process: torch's threads and denormal flushing. ``auto`` gives
    a test the cores idle now (softac.threads; what a test's actor forwards can use depends on the policy, which
    is not read yet)."""
    from softac.threads import resolve_threads

    choice = resolve_threads(run.threads, float("inf"))
    if choice is not None:
        torch.set_num_threads(choice.threads)
    torch.set_flush_denormal(run.flush_denormal)


def _override_text(item) -> str:
    return item if isinstance(item, str) else f"{item[0]}={item[1]}"


def testable_keys(env_cfg) -> str:
    """The env settings a test of a policy trained on ``env_cfg`` may override, in words."""
    from softac.envs.tasks import task_family

    try:
        family = task_family(env_cfg)
    except ConfigError:
        family = None
    return ", ".join((*(family.test_keys if family else ()), *TEST_KEYS_ANY))


def env_under_test(cfg: Config, spec: EnvSpec, overrides=()):
    """The env a run's policy is tested on: the run's own env with ``env.*`` overrides (``key=value`` strings or
    ``(dotted key, value)`` pairs), e.g. ``env.bipedal.terrain=random`` for a policy trained on one fixed terrain.

    Only env settings that keep the observation and action spaces of ``spec`` (the run's saved spec) may change: the
    networks read those leaves and act in those bounds. Anything else is a one-line :class:`ConfigError` naming what
    may be overridden. The new env is probed once here (one env made and closed)."""
    from softac.config import apply_overrides, to_dict
    from softac.envs.make import env_spec

    overrides = list(overrides)
    if not overrides:
        return cfg.env
    hint = testable_keys(cfg.env)
    for item in overrides:
        text = _override_text(item)
        key = (item.split("=", 1)[0] if isinstance(item, str) else item[0]).strip()
        if "=" not in text or not key.startswith("env."):
            raise ConfigError(f"{text}: a test changes the env only (and run settings that change neither the "
                              f"policy nor the env: {', '.join(RUN_SETTINGS)}); give env.* settings that keep the "
                              f"policy's observation and action spaces: {hint}")
    from softac.envs.tasks import FAMILIES, task_family

    family = task_family(cfg.env)
    for item in overrides:
        key = (item.split("=", 1)[0] if isinstance(item, str) else item[0]).strip()
        other = next((f for f in FAMILIES if key.startswith(f"env.{f.section}.") or key == f"env.{f.section}"), None)
        if other is not None and other is not family:
            raise ConfigError(f"{_override_text(item)}: env.{other.section} applies to {other.envs} only, and this "
                              f"run's env is {cfg.env.id}; give settings of its own env: {hint}")
    env = from_dict(apply_overrides(to_dict(cfg), overrides)).env
    got = env_spec(env)

    def leaves(s):
        return {k: (tuple(b.shape), str(b.dtype)) for k, b in s.observation_space.spaces.items()}

    said = " ".join(map(_override_text, overrides))
    if leaves(got) != leaves(spec):
        raise ConfigError(f"{said}: the observation becomes {leaves(got)}, the policy reads {leaves(spec)}; a test may "
                          f"override env settings that keep the run's spaces: {hint}")
    if got.action_low.shape != spec.action_low.shape or not (
            (got.action_low == spec.action_low).all() and (got.action_high == spec.action_high).all()):
        raise ConfigError(f"{said}: the actions become {got.action_low.tolist()}..{got.action_high.tolist()}, the "
                          f"policy acts in {spec.action_low.tolist()}..{spec.action_high.tolist()}; a test may "
                          f"override env settings that keep the run's spaces: {hint}")
    return env
