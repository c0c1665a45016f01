"""Learners: each builds its nets and optimizers and offers act(obs) and update(batch) -> metrics (the contract:
softac.algos.contract.Learner). Which class is whose ``algo.name`` the registry says (softac.learners).

The learner classes are ``SACLearner``, ``TD3Learner``, ``PPOLearner`` and ``SARSALearner``; ``softac.SAC`` and
its kin are the agents (``learn``, ``predict``, ``save``) that drive them.
"""

from softac.algos.sac import SACLearner
from softac.algos.ppo import PPOLearner
from softac.algos.sarsa import SARSALearner
from softac.algos.td3 import TD3Learner
from softac.learners import ByName, learner_entry

ALGOS = ByName("learner_class")  # algo.name -> learner class, a view of the registry


def make_algo(cfg, obs_space, action_dim: int, device="cpu"):
    return learner_entry(cfg.name).learner_class(cfg, obs_space, action_dim, device)


__all__ = ["SACLearner", "TD3Learner", "PPOLearner", "SARSALearner", "ALGOS", "make_algo"]
