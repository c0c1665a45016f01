"""Encoders: the modules that read named observation leaves and return one feature vector."""

from __future__ import annotations

import gymnasium as gym
import torch
from torch import nn

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "gelu": nn.GELU, "silu": nn.SiLU}


def mlp(sizes: list[int], activation: str = "relu", out_activation: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or out_activation:
            layers.append(ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


class FlatEncoder(nn.Module):
    """Flattens the chosen leaves to float and concatenates them: ``[B, sum(prod(shape))]``."""

    def __init__(self, space: gym.spaces.Dict, keys: tuple[str, ...]):
        super().__init__()
        self.keys = tuple(keys)
        self.out_dim = sum(int(torch.Size(space[k].shape).numel()) for k in self.keys)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        if len(self.keys) == 1:
            x = obs[self.keys[0]]
            return x.reshape(x.shape[0], -1).float()
        return torch.cat([obs[k].reshape(obs[k].shape[0], -1).float() for k in self.keys], dim=-1)


def resolve_keys(space: gym.spaces.Dict, keys) -> tuple[str, ...]:
    """``None`` means every leaf; otherwise each named leaf must exist."""
    from softac.config import ConfigError

    if keys is None:
        return tuple(space.spaces)
    missing = [k for k in keys if k not in space.spaces]
    if missing:
        raise ConfigError(f"observation keys {missing} not in the env's leaves; valid: {', '.join(space.spaces)}")
    return tuple(keys)


def make_encoder(space: gym.spaces.Dict, keys) -> nn.Module:
    return FlatEncoder(space, resolve_keys(space, keys))
