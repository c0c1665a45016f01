"""softac's task families: the env ids each covers, its typed options and how its env is made.

A family's options are one section of the env config (``env.bipedal``, ``env.parking``, ``env.racing``;
:data:`softac.config.TASK_OPTIONS`), and a section set for an env outside its family is a one-line error.
``make_env`` loops over :data:`FAMILIES` instead of branching on env ids. What a task reports (its episode
metrics, frame stacks, goal contract) it declares on its own env or wrapper (:mod:`softac.envs.spec`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import yaml

from softac.config import ConfigError, EnvConfig
from softac.envs import racing
from softac.envs.parking import CRASHES
from softac.envs.spec import SUCCESS, EpisodeMetric
from softac.envs.wrappers import BipedalWalkerTask


@dataclass(frozen=True)
class TaskFamily:
    section: str
    """The family's options: ``env.<section>`` (a field of EnvConfig)."""
    envs: str
    """The envs it covers, in words (for messages)."""
    covers: Callable[[str], bool]
    """Whether an env id (``module:Env-vN`` forms included) is one of the family's."""
    make: Callable[[EnvConfig, Any], gym.Env] | None = None
    """``make(cfg, render_mode)``: the family's own env, instead of ``gymnasium.make(id, **env.kwargs)``."""
    wrap: Callable[[gym.Env, Any], gym.Env] | None = None
    """``wrap(env, options)``: the family's wrapper around the env made by ``gymnasium.make`` or the user's factory."""
    scored: Callable[[Any], Any] | None = None
    """``scored(options)``: the options an evaluation runs with, the reward shaping that serves training alone
    taken off, so returns are the task's own score (report 003's refined reward shapes training only)."""


def _make_parking(cfg: EnvConfig, render_mode) -> gym.Env:
    from softac.envs.parking import make_parking  # imports highway-env only when parking is asked for

    return make_parking(cfg, render_mode)


def _wrap_bipedal(env: gym.Env, options) -> gym.Env:
    return BipedalWalkerTask(env, options.refined_reward, options.terrain, options.terrain_seed)


BIPED3D_ID = "softac/Biped3D-v0"


def _make_biped3d(cfg: EnvConfig, render_mode) -> gym.Env:
    from softac.envs.biped3d import make_task  # imports MuJoCo only when the biped is asked for

    return make_task(cfg, render_mode)


def register_biped3d() -> None:
    """softac/Biped3D-v0, by name: the registry imports MuJoCo only when the env is made."""
    if BIPED3D_ID not in gym.registry:
        gym.register(BIPED3D_ID, entry_point="softac.envs.biped3d:Biped3DEnv", max_episode_steps=2500)


FAMILIES = (
    TaskFamily("bipedal", "BipedalWalker", lambda env_id: env_id.split(":")[-1].startswith("BipedalWalker"),
               wrap=_wrap_bipedal, scored=lambda options: dataclasses.replace(options, refined_reward=False)),
    # Every parking id comes here, so a variant gets make_parking's answer (choose it with env.parking.*).
    TaskFamily("parking", "highway-env's parking-v0", lambda env_id: env_id.startswith("parking"), make=_make_parking),
    TaskFamily("racing", racing.ENV_ID, lambda env_id: env_id == racing.ENV_ID, make=racing.make_task),
    TaskFamily("biped3d", BIPED3D_ID, lambda env_id: env_id == BIPED3D_ID, make=_make_biped3d),
)


def task_family(cfg: EnvConfig, env_id: str | None = None) -> TaskFamily | None:
    """The family of ``env_id`` (default ``cfg.id``), None for a generic env; another family's section set in
    ``cfg`` is an error."""
    env_id = cfg.id if env_id is None else env_id
    family = next((f for f in FAMILIES if f.covers(env_id)), None)
    for other in FAMILIES:
        options = getattr(cfg, other.section)
        if other is not family and options != type(options)():
            neutral = " or start from the preset her (SAC + HER for any goal env)" if other.section == "parking" else ""
            raise ConfigError(f"env.{other.section} applies to {other.envs} only, not {env_id}; drop the section with "
                              f"env.{other.section}=null (its defaults){neutral}")
    return family


def scored_env(cfg: EnvConfig) -> EnvConfig:
    """``cfg`` as evaluations, tests and videos run it: the task's own score, without training-only shaping."""
    family = next((f for f in FAMILIES if f.covers(cfg.id)), None)
    if family is None or family.scored is None:
        return cfg
    return dataclasses.replace(cfg, **{family.section: family.scored(getattr(cfg, family.section))})


# --------------------------------------------------------------------------- the metrics runs declare
# What softac's tasks reported before a run directory kept its spec (env_spec.yaml): such a run declares the
# ones its eval.csv has columns for.
LEGACY_METRICS = (SUCCESS, CRASHES, racing.CARRACING_SCORE)


def run_metrics(run_dir) -> tuple[EpisodeMetric, ...]:
    """The episode metrics a run declares: ``RUN/env_spec.yaml``'s, else the legacy ones in its eval.csv."""
    run_dir = Path(run_dir)
    spec = run_dir / "env_spec.yaml"
    if spec.exists():
        data = yaml.safe_load(spec.read_text()) or {}
        return tuple(EpisodeMetric(str(m["info_key"]), str(m["name"]), str(m["label"]), bool(m.get("percent", False)))
                     for m in data.get("metrics") or ())
    evals = run_dir / "eval.csv"
    if not evals.exists():
        return ()
    with open(evals) as f:
        columns = set(f.readline().strip().split(","))
    return tuple(m for m in LEGACY_METRICS if m.name in columns)


def declared_metrics(run_dirs) -> tuple[EpisodeMetric, ...]:
    """The metrics any of ``run_dirs`` declares, each once (by column), in the order first declared."""
    metrics: dict[str, EpisodeMetric] = {}
    for d in run_dirs:
        for m in run_metrics(d):
            metrics.setdefault(m.name, m)
    return tuple(metrics.values())


def metric_text(metric: EpisodeMetric) -> str:
    """How a line of text or a plot names a figure: a rate by its column (``success rate``, ``crash rate``), any
    other figure by its label."""
    return metric.name.replace("_", " ") if metric.percent else metric.label
