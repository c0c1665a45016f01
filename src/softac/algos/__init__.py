"""Learners: each builds its nets and optimizers and offers act(obs) and update(batch) -> metrics."""

from softac.algos.sac import SAC
from softac.algos.ppo import PPO
from softac.algos.sarsa import SARSA
from softac.algos.td3 import TD3

ALGOS = {"sac": SAC}
ALGOS.update({"td3": TD3, "ppo": PPO, "sarsa": SARSA})


def make_algo(cfg, obs_space, action_dim: int, device="cpu"):
    return ALGOS[cfg.name](cfg, obs_space, action_dim, device)


__all__ = ["SAC", "TD3", "PPO", "SARSA", "ALGOS", "make_algo"]
