"""Envs: the only place that creates, wraps and seeds Gymnasium envs."""

from softac.envs.make import make_env, make_vector_env, seed_everything

__all__ = ["make_env", "make_vector_env", "seed_everything"]
