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

    def forward(self, obs: dict[str, torch.Tensor], features=None) -> torch.Tensor:
        # (``features``: as LeafEncoder's; a flat encoder encodes nothing, so there are none to reuse)
        if len(self.keys) == 1:
            x = obs[self.keys[0]]
            return x.reshape(x.shape[0], -1).float()
        return torch.cat([obs[k].reshape(obs[k].shape[0], -1).float() for k in self.keys], dim=-1)


def resolve_keys(space: gym.spaces.Dict, keys) -> tuple[str, ...]:
    """``None`` means every leaf; otherwise each named leaf must exist."""
    from softac.schema import ConfigError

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

    def forward(self, obs: dict[str, torch.Tensor], features: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        """``features``: leaves already encoded by the very leaf encoders this one reads (see ``leaf_features``),
        taken as they are instead of running those encoders again."""
        features = features or {}
        parts = [features[k] if k in features else self.leaf[k](obs[k]) if k in self.leaf
                 else obs[k].reshape(obs[k].shape[0], -1).float() for k in self.keys]
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)

    @torch.no_grad()
    def leaf_features(self, obs: dict[str, torch.Tensor], keys) -> dict[str, torch.Tensor]:
        """The features of the leaves ``keys`` without gradients, for every network that reads them so
        (``shared_without_gradients``): one pass of e.g. a shared CNN where each of them would run it."""
        return {k: self.leaf[k](obs[k]) for k in keys}


def shared_leaves(reader: nn.Module, owner: nn.Module, detached_only: bool = False) -> tuple[str, ...]:
    """The leaves whose encoder ``reader`` reuses from ``owner`` (``share_encoder``), read with gradients or through
    a ``Detached`` view; ``detached_only``: the latter alone."""
    if not (isinstance(reader, LeafEncoder) and isinstance(owner, LeafEncoder)):
        return ()
    return tuple(k for k, m in reader.leaf.items() if k in owner.leaf and (isinstance(m, Detached) or not detached_only)
                 and (m.module if isinstance(m, Detached) else m) is owner.leaf[k])


def shared_without_gradients(reader: nn.Module, owner: nn.Module) -> tuple[str, ...]:
    """The leaves whose encoder ``reader`` reads from ``owner`` without gradients (the actor's ``Detached`` view of
    the critics' shared encoder): features of those leaves that ``owner`` computed are ``reader``'s too, as long
    as the encoder's weights have not changed in between."""
    return shared_leaves(reader, owner, detached_only=True)


class StateDecoder(nn.Module):
    """g: the features of the image leaves the actor shares with the critics -> the vector leaves only the critics
    read (the privileged state), one linear map (``SACConfig.state_prediction``)."""

    def __init__(self, space: gym.spaces.Dict, encoder: LeafEncoder, image_keys: tuple[str, ...],
                 state_keys: tuple[str, ...]):
        super().__init__()
        self.image_keys, self.state_keys = tuple(image_keys), tuple(state_keys)
        in_dim = sum(encoder.leaf[k].out_dim for k in self.image_keys)
        self.linear = nn.Linear(in_dim, sum(int(torch.Size(space[k].shape).numel()) for k in self.state_keys))

    def forward(self, features: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.linear(torch.cat([features[k].float() for k in self.image_keys], dim=-1))

    def target(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The privileged leaves of ``obs``, flattened and concatenated: ``[B, D]``."""
        return torch.cat([obs[k].reshape(obs[k].shape[0], -1).float() for k in self.state_keys], dim=-1)


def privileged_split(space: gym.spaces.Dict, actor_encoder: nn.Module, critic_encoder: nn.Module, actor_keys,
                     critic_keys, option: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """An asymmetric agent's leaves: the image leaves whose encoder the actor shares with the critics, and the vector
    leaves only the critics read (the privileged state); a one-line error naming ``option`` when either is empty."""
    from softac.schema import ConfigError

    shared = shared_leaves(actor_encoder, critic_encoder)
    if not shared:
        raise ConfigError(f"{option} > 0 trains the image encoder the actor shares with the critics, and "
                          "they share none: it needs algo.share_encoder=true and an image or ViT-token leaf in "
                          f"both algo.actor_keys and algo.critic_keys (or {option}=0)")
    actor = set(resolve_keys(space, actor_keys))
    privileged = tuple(k for k in resolve_keys(space, critic_keys)
                       if k not in actor and not (is_image_leaf(space[k]) or is_token_leaf(space[k])))
    if not privileged:
        raise ConfigError(f"{option} > 0 is for critics that read vector leaves the actor does not, and there "
                          f"are none (actor: {', '.join(sorted(actor))}; critics: "
                          f"{', '.join(resolve_keys(space, critic_keys))}); set {option}=0")
    return shared, privileged


def make_state_decoder(space: gym.spaces.Dict, actor_encoder: nn.Module, critic_encoder: nn.Module,
                       actor_keys, critic_keys) -> StateDecoder:
    """The decoder of ``SACConfig.state_prediction``, or a one-line error when the nets have no image leaf in common
    or the critics read no vector leaf the actor lacks."""
    shared, privileged = privileged_split(space, actor_encoder, critic_encoder, actor_keys, critic_keys,
                                          "algo.state_prediction")
    return StateDecoder(space, critic_encoder, shared, privileged)


def make_observation_encoder(space: gym.spaces.Dict, actor_encoder: nn.Module, critic_encoder: nn.Module,
                             actor_keys, critic_keys, cfg) -> LeafEncoder:
    """The encoder of ``SACConfig.observation_critic``: the actor's leaves, its image leaves through the critics'
    own encoders with gradients (so that this critic's loss trains them), or a one-line error as
    ``privileged_split``'s."""
    privileged_split(space, actor_encoder, critic_encoder, actor_keys, critic_keys, "algo.observation_critic")
    return make_encoder(space, actor_keys, cfg, critic_encoder, detach_shared=False)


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
