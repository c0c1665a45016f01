"""A preallocated FIFO replay ring that keeps every observation leaf in its own dtype and shape."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from softac.config import ConfigError
from softac.device import memory_bytes  # noqa: F401 (re-exported: it was defined here; env workers use it too)


@dataclass
class Batch:
    """What a loss needs: ``discount = gamma * (1 - terminated)``, never a ``done`` flag."""

    obs: dict[str, torch.Tensor]
    action: torch.Tensor       # [B, A]
    reward: torch.Tensor       # [B]
    next_obs: dict[str, torch.Tensor]
    discount: torch.Tensor     # [B]


def torch_dtype(np_dtype) -> torch.dtype:
    return torch.from_numpy(np.zeros(0, dtype=np_dtype)).dtype


def leaf_bytes(obs_space: gym.spaces.Dict, keys) -> int:
    """Bytes of one observation's ``keys`` leaves as the replay stores them (each in its own dtype)."""
    return sum(int(np.prod(obs_space[k].shape, dtype=np.int64)) * np.dtype(obs_space[k].dtype).itemsize for k in keys)


def check_fits(nbytes: int, capacity: int, device: torch.device) -> None:
    """Refuse, before allocating, a replay larger than the memory it would live in: preallocated, it would
    otherwise fail at once with an allocator traceback, or be overcommitted and kill the run once it fills."""
    total = memory_bytes(device)
    if total is not None and nbytes > total:
        gib = lambda n: f"{n / 2**30:,.1f} GiB"
        raise ConfigError(f"buffer.capacity: {capacity:,} transitions need {gib(nbytes)} of replay memory, and "
                          f"{'this machine' if device.type == 'cpu' else str(device)} has {gib(total)}; valid here: "
                          f"at most about {capacity * total // nbytes:,}")


class ReplayBuffer:
    """Stores ``(s, a, r, s', terminated)``; ``s'`` is the true next observation, also at a time limit.

    ``sample`` gathers into tensors allocated once, so a batch is valid until the next ``sample``.
    """

    SLOT_EXTRA_BYTES = 0  # what a subclass stores per slot besides (s, a, r, s', terminated)

    def __init__(self, capacity: int, obs_space: gym.spaces.Dict, action_dim: int, gamma: float,
                 batch_size: int, device="cpu", seed: int = 0):
        self.capacity, self.gamma, self.batch_size = capacity, gamma, batch_size
        self.device = torch.device(device)
        per_slot = 2 * leaf_bytes(obs_space, obs_space.spaces) + 4 * action_dim + 4 + 4 + self.SLOT_EXTRA_BYTES
        check_fits(capacity * per_slot, capacity, self.device)
        leaves = {k: (tuple(s.shape), torch_dtype(s.dtype)) for k, s in obs_space.spaces.items()}
        self.obs = {k: torch.empty((capacity, *shape), dtype=dt, device=self.device) for k, (shape, dt) in leaves.items()}
        self.next_obs = {k: torch.empty_like(v) for k, v in self.obs.items()}
        self.action = torch.empty((capacity, action_dim), dtype=torch.float32, device=self.device)
        self.reward = torch.empty(capacity, dtype=torch.float32, device=self.device)
        self.terminated = torch.empty(capacity, dtype=torch.float32, device=self.device)
        self.pos, self.size = 0, 0
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self._out = self._alloc(batch_size)
        self._idx = torch.empty(batch_size, dtype=torch.long, device=self.device)

    def __len__(self) -> int:
        return self.size

    def _alloc(self, n: int) -> Batch:
        return Batch(obs={k: torch.empty((n, *v.shape[1:]), dtype=v.dtype, device=self.device) for k, v in self.obs.items()},
                     action=torch.empty((n, self.action.shape[1]), device=self.device),
                     reward=torch.empty(n, device=self.device),
                     next_obs={k: torch.empty((n, *v.shape[1:]), dtype=v.dtype, device=self.device) for k, v in self.obs.items()},
                     discount=torch.empty(n, device=self.device))

    def add(self, obs: dict, action, reward, next_obs: dict, terminated) -> None:
        """Add ``n`` transitions (leading axis = env index)."""
        n = len(reward)
        idx = (self.pos + np.arange(n)) % self.capacity
        if n == 1:
            idx = int(idx[0])
            sl = slice(idx, idx + 1)
        else:
            sl = torch.as_tensor(idx, device=self.device)
        for k in self.obs:
            self.obs[k][sl] = torch.as_tensor(obs[k], device=self.device)
            self.next_obs[k][sl] = torch.as_tensor(next_obs[k], device=self.device)
        self.action[sl] = torch.as_tensor(action, dtype=torch.float32, device=self.device)
        self.reward[sl] = torch.as_tensor(reward, dtype=torch.float32, device=self.device)
        self.terminated[sl] = torch.as_tensor(terminated, dtype=torch.float32, device=self.device)
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int | None = None) -> Batch:
        """Uniform sample with replacement, gathered into the preallocated batch."""
        if batch_size is not None and batch_size != self.batch_size:
            out, idx = self._alloc(batch_size), torch.empty(batch_size, dtype=torch.long, device=self.device)
        else:
            out, idx = self._out, self._idx
        torch.randint(0, self.size, idx.shape, generator=self.generator, out=idx, device=self.device)
        self.gather(idx, out)
        out.discount.mul_(-self.gamma).add_(self.gamma)  # gamma * (1 - terminated)
        return out

    def gather(self, idx: torch.Tensor, out: Batch) -> Batch:
        """Copy the transitions ``idx`` into ``out``; ``out.discount`` holds ``terminated`` until it is formed."""
        for k in self.obs:
            torch.index_select(self.obs[k], 0, idx, out=out.obs[k])
            torch.index_select(self.next_obs[k], 0, idx, out=out.next_obs[k])
        torch.index_select(self.action, 0, idx, out=out.action)
        torch.index_select(self.reward, 0, idx, out=out.reward)
        torch.index_select(self.terminated, 0, idx, out=out.discount)
        return out

    # -- checkpoints
    def state_dict(self) -> dict:
        n = self.size
        return {"obs": {k: v[:n].clone() for k, v in self.obs.items()},
                "next_obs": {k: v[:n].clone() for k, v in self.next_obs.items()},
                "action": self.action[:n].clone(), "reward": self.reward[:n].clone(),
                "terminated": self.terminated[:n].clone(), "pos": self.pos, "size": n,
                "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        n = state["size"]
        if n > self.capacity:
            raise ValueError(f"saved buffer holds {n} transitions, capacity is {self.capacity}")
        for k in self.obs:
            self.obs[k][:n] = state["obs"][k]
            self.next_obs[k][:n] = state["next_obs"][k]
        self.action[:n] = state["action"]
        self.reward[:n] = state["reward"]
        self.terminated[:n] = state["terminated"]
        self.pos, self.size = state["pos"], n
        self.generator.set_state(state["generator"])
