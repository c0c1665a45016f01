"""Encoders: the modules that read named observation leaves and return one feature vector."""

from __future__ import annotations

import contextlib

import gymnasium as gym
import numpy as np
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


def is_image_leaf(space: gym.spaces.Space) -> bool:
    """uint8 ``[C, H, W]`` (a frame stack): read by a CNN."""
    return isinstance(space, gym.spaces.Box) and space.dtype == np.uint8 and len(space.shape) == 3


def is_token_leaf(space: gym.spaces.Space) -> bool:
    """Float ``[S, T, D]`` (stored frozen ViT tokens of a frame stack): read by a trainable head."""
    return isinstance(space, gym.spaces.Box) and np.issubdtype(space.dtype, np.floating) and len(space.shape) == 3


class Detached(nn.Module):
    """Another network's encoder, read without gradients: the actor's view of the critic's shared encoder."""

    def __init__(self, module: nn.Module):
        super().__init__()
        self.module = module
        self.out_dim = module.out_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.module(x)


class LeafEncoder(nn.Module):
    """Each leaf by its own encoder (image: CNN; ViT tokens: a head; vectors: flattened), concatenated."""

    def __init__(self, space: gym.spaces.Dict, keys: tuple[str, ...], cnn_channels=(32, 64, 64), features: int = 256,
                 shared: "LeafEncoder | None" = None, detach_shared: bool = True, frames_centred: bool = False):
        super().__init__()
        from softac.nets.cnn import NatureCNN
        from softac.nets.vit import FeatureHead

        self.keys = tuple(keys)
        self.leaf = nn.ModuleDict()
        dims = []
        for k in self.keys:
            s = space[k]
            if shared is not None and k in shared.leaf:
                module = shared.leaf[k]
                self.leaf[k] = Detached(module) if detach_shared else module
            elif is_image_leaf(s):
                self.leaf[k] = NatureCNN(s.shape[0], s.shape[-1], features, tuple(cnn_channels), frames_centred)
            elif is_token_leaf(s):
                self.leaf[k] = FeatureHead(*s.shape, out_dim=features)
            dims.append(self.leaf[k].out_dim if k in self.leaf else int(torch.Size(s.shape).numel()))
        self.out_dim = sum(dims)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        parts = [_leaf_features(self.leaf[k], obs[k]) if k in self.leaf
                 else obs[k].reshape(obs[k].shape[0], -1).float() for k in self.keys]
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)


_REUSED: dict | None = None  # (leaf encoder, input) -> features, inside ``reused_features``


def _leaf_features(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    if _REUSED is None:
        return module(x)
    owner = module.module if isinstance(module, Detached) else module  # the actor's view of a shared encoder
    key = (id(owner), id(x))
    if key in _REUSED:
        return _REUSED[key][1]
    out = module(x)
    if not out.requires_grad:  # only features that carry no graph are interchangeable between networks
        _REUSED[key] = (x, out)  # (x held, so that its id stays its own)
    return out


@contextlib.contextmanager
def reused_features():
    """Within the block each leaf encoder computes its features of an input tensor once, for every network that
    reads it without gradients (a shared encoder read detached, or frozen): e.g. pi(.|s) and Q(s, a~) after the
    critics' step read the same CNN features of s. The encoders' weights must not change inside the block."""
    global _REUSED
    outer, _REUSED = _REUSED, {}
    try:
        yield
    finally:
        _REUSED = outer


def make_encoder(space: gym.spaces.Dict, keys, cfg=None, shared: nn.Module | None = None,
                 detach_shared: bool = True) -> nn.Module:
    """The encoder of the leaves ``keys``: flat when they are all vectors, else one encoder per leaf.

    ``cfg`` (a learner config) may set ``cnn_channels``, ``encoder_features`` and ``frames_centred``; ``shared`` is another
    network's :class:`LeafEncoder` whose trainable leaf encoders are reused (``detach_shared``: without
    gradients from this network's loss).
    """
    keys = resolve_keys(space, keys)
    if not any(is_image_leaf(space[k]) or is_token_leaf(space[k]) for k in keys):
        return FlatEncoder(space, keys)
    return LeafEncoder(space, keys, getattr(cfg, "cnn_channels", (32, 64, 64)), getattr(cfg, "encoder_features", 256),
                       shared if isinstance(shared, LeafEncoder) else None, detach_shared,
                       getattr(cfg, "frames_centred", False))


@contextlib.contextmanager
def frozen(module: nn.Module):
    """Gradients flow through ``module`` to its inputs, but no weight gradients are computed for it."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)
