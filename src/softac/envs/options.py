"""The env section of a config (``env.*``): the task, how it is made and wrapped, and the options of each task
family and of partial observability, each defined beside the code that reads it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from softac.envs.parking import ParkingConfig
from softac.envs.pomdp import PomdpConfig
from softac.envs.racing import RacingConfig
from softac.envs.tasks import Biped3DConfig
from softac.envs.wrappers import BipedalConfig
from softac.schema import bounded

__all__ = ["EnvConfig", "BipedalConfig", "ParkingConfig", "RacingConfig", "Biped3DConfig", "PomdpConfig"]


@dataclass(frozen=True)
class EnvConfig:
    id: str = "Pendulum-v1"
    """Gymnasium id: any registered env (softac's own tasks included), or ``module:Env-vN``, which imports
    ``module`` (it registers the env) first, as ``gymnasium.make`` does."""
    imports: tuple[str, ...] = ()
    """Modules imported before the env is made, in every process that makes one (train, eval, video, export,
    inspect, compare's runs, async env workers): where the user's own envs and wrappers are registered.
    Looked for on sys.path, then in the working directory."""
    wrappers: tuple[str, ...] = ()
    """The user's own wrappers, ``module:Name`` each (a ``gymnasium.Wrapper`` class or a function env -> env), applied
    in order around the task before softac's own (actions to [-1, 1], dict leaves), so they see the env's own spaces."""
    max_episode_steps: Optional[int] = bounded(None, 1, 10_000_000)
    """Time limit in env steps; null keeps the env's own limit (at most 10 million: an episode must end)."""
    n_envs: int = bounded(1, 1, 1024)
    """Envs stepped in parallel by the collector (async processes when > 1; at most as many as the machine's
    memory holds, which a run checks as it starts)."""
    step_beside_update: bool = False
    """Off-policy learners: step the envs in their own process(es) while the learner's update runs, so
    an env step costs only its round trip (the update then samples the replay without the step in
    flight). Pays off only where an env step costs well over the ~0.3 ms round trip (BENCHMARKS.md)."""
    kwargs: dict = field(default_factory=dict)
    """Extra keyword arguments passed to ``gymnasium.make`` (e.g. ``{hardcore: true}``); softac's own tasks take
    their options in their sections below."""
    bipedal: BipedalConfig = field(default_factory=BipedalConfig)
    """BipedalWalker options (``env.id: BipedalWalker-v3`` or ``BipedalWalkerHardcore-v3``, report 003)."""
    parking: ParkingConfig = field(default_factory=ParkingConfig)
    """highway-env parking options (``env.id: parking-v0``, report 002)."""
    racing: RacingConfig = field(default_factory=RacingConfig)
    """Racing options (``env.id: softac/Racing-v0``, report 000)."""
    biped3d: Biped3DConfig = field(default_factory=Biped3DConfig)
    """MuJoCo 3D biped options (``env.id: softac/Biped3D-v0``, report 001 §3.2)."""
    pomdp: PomdpConfig = field(default_factory=PomdpConfig)
    """Partially observed variants of the task (masked dims, flicker, noise): any env with a Box observation."""
