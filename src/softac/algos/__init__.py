"""Learners: each builds its nets and optimizers and offers act(obs) and update(batch) -> metrics (the contract:
softac.algos.contract.Learner). Which class is whose ``algo.name`` the registry says (softac.learners)."""

from softac.algos.sac import SAC
from softac.algos.ppo import PPO
from softac.algos.sarsa import SARSA
from softac.algos.td3 import TD3
from softac.learners import ByName, learner_entry

ALGOS = ByName("learner_class")  # algo.name -> learner class, a view of the registry


def make_algo(cfg, obs_space, action_dim: int, device="cpu"):
    return learner_entry(cfg.name).learner_class(cfg, obs_space, action_dim, device)


__all__ = ["SAC", "TD3", "PPO", "SARSA", "ALGOS", "make_algo"]
