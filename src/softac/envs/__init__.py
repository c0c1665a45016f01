"""Envs: the only place that creates, wraps and seeds Gymnasium envs."""

from softac.envs.make import make_env, make_vector_env, seed_everything
from softac.envs import parking as _goal_tasks  # noqa: F401  (registers softac/PointGoal-v0)
from softac.envs import racing as _racing
from softac.envs import tasks as _tasks

_racing.register()  # softac/Racing-v0
_tasks.register_biped3d()  # softac/Biped3D-v0

__all__ = ["make_env", "make_vector_env", "seed_everything"]
