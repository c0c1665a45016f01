"""Learners: each builds its nets and optimizers and offers act(obs) and update(batch) -> metrics."""

from softac.algos.sac import SAC

ALGOS = {"sac": SAC}


def make_algo(cfg, obs_space, action_dim: int, device="cpu"):
    return ALGOS[cfg.name](cfg, obs_space, action_dim, device)


__all__ = ["SAC", "ALGOS", "make_algo"]
