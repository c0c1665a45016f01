"""Exploration noise for deterministic actors: Gaussian, or Ornstein-Uhlenbeck (temporally correlated).

Both draw from torch's global generator, which the trainer seeds and saves with each checkpoint,
so a resumed run draws the same noise the uninterrupted run would have. One noise state per env.
"""

from __future__ import annotations

import math

import torch


class GaussianNoise:
    """eps ~ N(0, sigma^2), independent at every step."""

    def __init__(self, sigma: float, action_dim: int, device="cpu"):
        self.sigma, self.action_dim, self.device = sigma, action_dim, torch.device(device)

    def sample(self, n: int) -> torch.Tensor:
        return self.sigma * torch.randn(n, self.action_dim, device=self.device)

    def reset(self, done: torch.Tensor | None = None) -> None:
        """Nothing to reset: Gaussian noise has no state."""

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass


class OrnsteinUhlenbeckNoise:
    """x_{t+1} = x_t + theta (mu - x_t) dt + sigma sqrt(dt) N(0, 1)  (Euler-Maruyama step of the OU process).

    x reverts to mu at rate theta; its stationary distribution is N(mu, sigma^2 / (2 theta)) (for small dt).
    ``reset(done)`` puts the finished envs' state back to mu, so every episode starts afresh.
    """

    def __init__(self, theta: float, sigma: float, mu: float, dt: float, action_dim: int, device="cpu"):
        self.theta, self.sigma, self.mu, self.dt = theta, sigma, mu, dt
        self.action_dim, self.device = action_dim, torch.device(device)
        self.x: torch.Tensor | None = None  # [n_envs, A], sized on the first sample

    def sample(self, n: int) -> torch.Tensor:
        if self.x is None or self.x.shape[0] != n:
            self.x = torch.full((n, self.action_dim), self.mu, device=self.device)
        self.x = (self.x + self.theta * (self.mu - self.x) * self.dt
                  + self.sigma * math.sqrt(self.dt) * torch.randn_like(self.x))
        return self.x

    def reset(self, done: torch.Tensor | None = None) -> None:
        if self.x is None:
            return
        if done is None:
            self.x.fill_(self.mu)
        else:
            self.x[torch.as_tensor(done, dtype=torch.bool, device=self.device)] = self.mu

    def state_dict(self) -> dict:
        return {"x": None if self.x is None else self.x.clone()}

    def load_state_dict(self, state: dict) -> None:
        self.x = None if state.get("x") is None else state["x"].to(self.device).clone()


def make_noise(cfg, action_dim: int, device="cpu"):
    """The exploration noise ``cfg.exploration`` names, from a TD3Config."""
    if cfg.exploration == "ou":
        return OrnsteinUhlenbeckNoise(cfg.ou_theta, cfg.exploration_sigma, cfg.ou_mu, cfg.ou_dt, action_dim, device)
    return GaussianNoise(cfg.exploration_sigma, action_dim, device)
