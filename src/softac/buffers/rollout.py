"""The on-policy rollout: ``n_steps x n_envs`` transitions with the policy's log-probs and values, used once."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class RolloutBatch:
    """One minibatch of a finished rollout, flattened over (step, env)."""

    obs: dict[str, torch.Tensor]
    action: torch.Tensor       # [B, A] the sampled (unclipped) action whose log-prob was stored
    old_log_prob: torch.Tensor  # [B]
    old_value: torch.Tensor    # [B]
    advantage: torch.Tensor    # [B]
    returns: torch.Tensor      # [B]


class RolloutBuffer:
    """Preallocated ``[T, n, ...]`` tensors; filled step by step, read as shuffled minibatches, then cleared.

    ``next_value`` holds V(s_{t+1}) where the episode ended in a truncation (the bootstrap a time limit
    keeps); elsewhere the next value is the following row's value, or the bootstrap given at ``finish``.
    """

    FIELDS = ("action", "log_prob", "value", "reward", "terminated", "done", "next_value")

    def __init__(self, n_steps: int, n_envs: int, obs_shapes: dict[str, tuple], action_dim: int, device="cpu",
                 obs_dtypes: dict[str, torch.dtype] | None = None):
        self.n_steps, self.n_envs, self.device = n_steps, n_envs, torch.device(device)
        t, n = n_steps, n_envs
        # Leaves keep their dtype where given (uint8 frames stay uint8: the CNN scales uint8 frames to [0, 1], so
        # a frame stored as a float would reach it unscaled in the update and scaled when the policy acts).
        dtypes = obs_dtypes or {}
        self.obs = {k: torch.zeros((t, n, *s), dtype=dtypes.get(k, torch.float32), device=self.device)
                    for k, s in obs_shapes.items()}
        self.action = torch.zeros((t, n, action_dim), device=self.device)
        self.log_prob, self.value, self.reward = (torch.zeros((t, n), device=self.device) for _ in range(3))
        self.terminated, self.done, self.next_value = (torch.zeros((t, n), device=self.device) for _ in range(3))
        self.pos = 0
        # On the CPU each step writes through numpy views of the storage (~1 us a field, against ~5-10 us for
        # a torch conversion and indexed copy); the views stay valid because nothing reallocates the storage.
        self._views = None if self.device.type != "cpu" else (
            {k: v.numpy() for k, v in self.obs.items()}, [getattr(self, name).numpy() for name in self.FIELDS])

    @property
    def full(self) -> bool:
        return self.pos == self.n_steps

    def add(self, obs: dict, action, log_prob, value, reward, terminated, done, next_value) -> None:
        """One step of every env: numpy arrays (or tensors), cast to the storage's dtypes."""
        t = self.pos
        if self._views is not None:
            obs_views, field_views = self._views
            for k, v in obs.items():
                obs_views[k][t] = v
            for view, v in zip(field_views, (action, log_prob, value, reward, terminated, done, next_value)):
                view[t] = v
            self.pos += 1
            return
        for k, v in obs.items():
            self.obs[k][t] = v
        for name, v in zip(self.FIELDS, (action, log_prob, value, reward, terminated, done, next_value)):
            getattr(self, name)[t] = torch.as_tensor(v, dtype=torch.float32, device=self.device)
        self.pos += 1

    def bootstrapped_next_value(self, last_value: torch.Tensor) -> torch.Tensor:
        """V(s_{t+1}) for every row: the next row's value, the stored truncation value where an episode
        ended, and ``last_value`` (V of the observation after the last step) for the last row.  ``[T, n]``"""
        following = torch.cat([self.value[1:], last_value[None]], 0)
        return torch.where(self.done.bool(), self.next_value, following)

    def minibatches(self, batch_size: int, advantage: torch.Tensor, returns: torch.Tensor):
        """Shuffled minibatches over all ``T * n`` transitions (torch's global generator: resumable)."""
        total = self.n_steps * self.n_envs
        flat = lambda x: x.reshape(total, *x.shape[2:])
        obs = {k: flat(v) for k, v in self.obs.items()}
        action, log_prob, value = flat(self.action), flat(self.log_prob), flat(self.value)
        advantage, returns = flat(advantage), flat(returns)
        perm = torch.randperm(total, device=self.device)
        for start in range(0, total, batch_size):
            idx = perm[start:start + batch_size]
            yield RolloutBatch({k: v[idx] for k, v in obs.items()}, action[idx], log_prob[idx], value[idx],
                               advantage[idx], returns[idx])

    def clear(self) -> None:
        self.pos = 0

    # -- checkpoints: a rollout in progress is saved, so a resumed run completes the same rollout
    def state_dict(self) -> dict:
        p = self.pos
        return {"pos": p, "obs": {k: v[:p].clone() for k, v in self.obs.items()},
                **{name: getattr(self, name)[:p].clone() for name in self.FIELDS}}

    def load_state_dict(self, state: dict) -> None:
        p = state["pos"]
        for k in self.obs:
            self.obs[k][:p] = state["obs"][k]
        for name in self.FIELDS:
            getattr(self, name)[:p] = state[name]
        self.pos = p
