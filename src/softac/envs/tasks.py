"""softac's task families: the env ids each covers, its typed options and how its env is made.

A family's options are one section of the env config (``env.bipedal``, ``env.parking``, ``env.racing``;
:attr:`TaskFamily.options`), and a section set for an env outside its family is a one-line error.
``make_env`` loops over :data:`FAMILIES` instead of branching on env ids. What a task reports (its episode
metrics, frame stacks, goal contract) it declares on its own env or wrapper (:mod:`softac.envs.spec`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Literal

import gymnasium as gym
import yaml

from softac.envs import racing
from softac.envs.parking import CRASHES, ParkingConfig
from softac.envs.spec import SUCCESS, EpisodeMetric
from softac.envs.wrappers import BipedalConfig, BipedalWalkerTask
from softac.schema import ConfigError, bounded

if TYPE_CHECKING:
    from softac.envs.options import EnvConfig


@dataclass(frozen=True)
class TaskFamily:
    section: str
    """The family's options: ``env.<section>`` (a field of EnvConfig)."""
    options: type
    """The options' schema, a frozen dataclass (its defaults are the section's)."""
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
    shaping: Callable[[Any], str | None] | None = None
    """``shaping(options)``: the name of the training-only reward shaping the options turn on (a plot's label),
    None where they turn on none."""
    test_keys: tuple[str, ...] = ()
    """The settings a test of a trained policy may change (``softac eval RUN KEY=VALUE``, a comparison's tests):
    they keep the observation and action spaces its networks were built for (named in the refusals)."""
    test_example: tuple[str, Any] | None = None
    """One such override, ``(key, value)``, as the help and the errors show it."""
    replays: Callable[[Any], tuple[str, str] | None] | None = None
    """``replays(options)``: ``(why, what tests new episodes instead)`` in words, where the deterministic policy
    replays one episode whatever the episode's seed (one fixed terrain); None where episodes differ."""
    features: Callable[[Any], Any] | None = None
    """``features(options)``: the frozen feature extractor of the env's ``features`` leaf (the ViT, in fp32, as
    export, inspect and probe run it beside the actor), None where the options compute none."""
    without_features: Callable[[Any], Any] | None = None
    """``without_features(options)``: the options with no ``features`` leaf (the frames alone)."""
    frame_size: str | None = None
    """The option giving the side of the square frames of its ``image`` leaf."""
    state_names: tuple[str, ...] = ()
    """The names of the numbers of its ``state`` leaf, in order."""
    pretraining_env: Callable[[], Any] | None = None
    """The env (an EnvConfig) whose frames a backbone's pretraining (``softac pretrain dino``) learns from by
    default."""
    older_keys: tuple[str, ...] = ()
    """Env keys of older versions that are the section's keys now (``env.terrain`` -> ``env.bipedal.terrain``)."""
    options_were_kwargs: bool = False
    """Older versions took the options as ``env.kwargs`` (they keep loading into the section)."""


def _make_parking(cfg: EnvConfig, render_mode) -> gym.Env:
    from softac.envs.parking import make_parking  # imports highway-env only when parking is asked for

    return make_parking(cfg, render_mode)


def _wrap_bipedal(env: gym.Env, options) -> gym.Env:
    return BipedalWalkerTask(env, options.refined_reward, options.terrain, options.terrain_seed)


def _bipedal_replays(options) -> tuple[str, str] | None:
    if options.terrain != "fixed":
        return None
    return (f"one fixed terrain, env.bipedal.terrain_seed={options.terrain_seed}",
            "env.bipedal.terrain=random tests it on new terrains")


def _racing_pretraining_env():
    from softac.envs.options import EnvConfig

    # Report 000's view: 64x64 grey frames, 2 physics frames per action (racing-asymmetric's settings).
    return EnvConfig(id=racing.ENV_ID, racing=racing.RacingConfig(size=64, frame_stack=4, action_repeat=2))


BIPED3D_ID = "softac/Biped3D-v0"


# Here, not in softac.envs.biped3d, which imports MuJoCo.
@dataclass(frozen=True)
class Biped3DConfig:
    """softac/Biped3D-v0's options (report 001 §3.2, MuJoCo): ``env.biped3d.*``. The reward is the sum of nine
    weighted terms (each weight below; a penalty's weight is negative), each reported in ``info["reward_terms"]``."""

    frame_skip: int = bounded(5, 1)
    """Physics steps of 4 ms per action: the control period is 4 ms x frame_skip (5: 50 Hz)."""
    episode_steps: int = bounded(2500, 1)
    """Time limit in actions (report 001's fig. 4 shows 2,500-step episodes)."""
    terminate_on_fall: bool = False
    """End the episode when the robot falls. false (report 001): a fallen robot may get up again."""
    fall_height: float = bounded(0.55, 0.0, lo_open=True)
    """Pelvis height (m) below which the robot is fallen (standing with straight legs: 0.96)."""
    flag_distance: tuple[float, float] = bounded((5.0, 10.0), 1.0)
    """The flag's distance (m) from the pelvis is drawn uniformly from this range at each reset and each new flag;
    at least 1 m, so it never appears inside the robot."""
    flag_bearing: float = bounded(90.0, 0.0, 180.0)
    """The flag's bearing is drawn uniformly from +- this many degrees around the pelvis heading (180: anywhere)."""
    reach_radius: float = bounded(0.5, 0.0, lo_open=True)
    """The flag is reached when the pelvis is within this horizontal distance (m) of it."""
    after_reach: Literal["move", "end"] = "move"
    """What reaching the flag does: ``move`` places a new flag (the episode goes on), ``end`` ends the episode."""
    target_speed: float = bounded(1.0, 0.0, lo_open=True)
    """Walking speed (m/s) at which the speed term saturates."""
    reset_noise: float = bounded(0.02, 0.0)
    """Uniform noise (rad, rad/s) on the standing pose's joint angles and velocities at reset."""
    progress_weight: float = 10.0
    """Per metre the pelvis travelled along its heading in the last step, while upright."""
    speed_weight: float = 0.1
    """Per step, times the forward speed over target_speed clipped to [-1, 1], while upright."""
    fall_weight: float = -20.0
    """Once, at the step the pelvis drops below fall_height."""
    fallen_weight: float = -0.1
    """Per step spent fallen."""
    get_up_try_weight: float = 5.0
    """Per metre of new pelvis height gained while fallen (the best height since the fall, up to fall_height)."""
    get_up_weight: float = 5.0
    """Once, at the step the pelvis rises back above fall_height."""
    feet_contact_weight: float = 0.05
    """Per step, times the share of feet touching the ground (0, 0.5, 1), while upright."""
    approach_weight: float = 10.0
    """Per metre the flag came closer in the last step."""
    reach_weight: float = 100.0
    """Once per flag reached."""



def _make_biped3d(cfg: EnvConfig, render_mode) -> gym.Env:
    from softac.envs.biped3d import make_task  # imports MuJoCo only when the biped is asked for

    return make_task(cfg, render_mode)


def register_biped3d() -> None:
    """softac/Biped3D-v0, by name: the registry imports MuJoCo only when the env is made."""
    if BIPED3D_ID not in gym.registry:
        gym.register(BIPED3D_ID, entry_point="softac.envs.biped3d:Biped3DEnv", max_episode_steps=2500)


FAMILIES = (
    TaskFamily("bipedal", BipedalConfig, "BipedalWalker", lambda env_id: env_id.split(":")[-1].startswith("BipedalWalker"),
               wrap=_wrap_bipedal, scored=lambda options: dataclasses.replace(options, refined_reward=False),
               shaping=lambda options: "refined reward" if options.refined_reward else None,
               test_keys=("env.bipedal.terrain", "env.bipedal.terrain_seed",
                          "env.id (BipedalWalker-v3 <-> BipedalWalkerHardcore-v3)"),
               test_example=("env.bipedal.terrain", "random"), replays=_bipedal_replays,
               older_keys=("refined_reward", "terrain", "terrain_seed")),
    # Every parking id comes here, so a variant gets make_parking's answer (choose it with env.parking.*).
    TaskFamily("parking", ParkingConfig, "highway-env's parking-v0", lambda env_id: env_id.startswith("parking"),
               make=_make_parking,
               test_keys=("env.parking.walls", "env.parking.parked_vehicles", "env.parking.episode_steps")),
    TaskFamily("racing", racing.RacingConfig, racing.ENV_ID, lambda env_id: env_id == racing.ENV_ID,
               make=racing.make_task,
               test_keys=("env.racing.rules", "env.racing.max_frames", "env.racing.offroad_limit",
                          "env.racing.no_progress_limit"),
               features=racing.frozen_vit, without_features=lambda options: dataclasses.replace(options, features=None),
               frame_size="size", state_names=racing.STATE_NAMES,
               pretraining_env=_racing_pretraining_env, options_were_kwargs=True),
    TaskFamily("biped3d", Biped3DConfig, BIPED3D_ID, lambda env_id: env_id == BIPED3D_ID, make=_make_biped3d,
               test_keys=("env.biped3d.flag_distance", "env.biped3d.flag_bearing", "env.biped3d.reset_noise",
                          "env.biped3d.terminate_on_fall", "env.biped3d.episode_steps")),
)


def family_of(env_id: str) -> TaskFamily | None:
    """The family covering ``env_id``, None for a generic env (nothing else checked)."""
    return next((f for f in FAMILIES if f.covers(env_id)), None)


def _options(cfg: EnvConfig) -> tuple[TaskFamily | None, Any]:
    family = family_of(cfg.id)
    return family, (getattr(cfg, family.section) if family else None)


def training_shaping(cfg: EnvConfig) -> str | None:
    """The name of the training-only reward shaping ``cfg`` turns on, None for none."""
    family, options = _options(cfg)
    return family.shaping(options) if family and family.shaping else None


def replays_one_episode(cfg: EnvConfig) -> tuple[str, str] | None:
    """``(why, what tests new episodes instead)`` where the deterministic policy replays one episode on ``cfg``
    whatever the episode's seed (BipedalWalker's fixed terrain), else None."""
    family, options = _options(cfg)
    return family.replays(options) if family and family.replays else None


def test_example() -> tuple[str, Any]:
    """An override a test of a policy may give, ``(key, value)``, for the help and the errors."""
    return next(f.test_example for f in FAMILIES if f.test_example)


def frozen_features(cfg: EnvConfig):
    """The frozen extractor of ``cfg``'s ``features`` leaf (fp32, eval mode), None where it has none."""
    family, options = _options(cfg)
    return family.features(options) if family and family.features else None


def without_features(cfg: EnvConfig) -> EnvConfig:
    """``cfg`` with no ``features`` leaf: its frames alone."""
    family, options = _options(cfg)
    if not (family and family.without_features):
        return cfg
    return dataclasses.replace(cfg, **{family.section: family.without_features(options)})


def vision_key(name: str) -> str:
    """The dotted key of the option ``name`` of the task whose frames the vision tools (``softac pretrain``,
    ``probe``, ``inspect``) read by default (:func:`pretraining_env`): ``vit_path`` -> ``env.racing.vit_path``."""
    family = next(f for f in FAMILIES if f.pretraining_env)
    return f"env.{family.section}.{name}"


def frame_size(cfg: EnvConfig) -> tuple[int, str] | None:
    """``(side, its dotted key)`` of the square frames of ``cfg``'s ``image`` leaf where its options set it."""
    family, options = _options(cfg)
    if not (family and family.frame_size):
        return None
    return getattr(options, family.frame_size), f"env.{family.section}.{family.frame_size}"


def state_names(cfg: EnvConfig, k: int) -> tuple[str, ...]:
    """The names of the ``k`` numbers of ``cfg``'s ``state`` leaf: its family's, else ``state[j]``."""
    family = family_of(cfg.id)
    if family and len(family.state_names) == k:
        return family.state_names
    return tuple(f"state[{j}]" for j in range(k))


def pretraining_env() -> EnvConfig:
    """The env whose frames a backbone's pretraining learns from by default."""
    return next(f.pretraining_env for f in FAMILIES if f.pretraining_env)()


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
