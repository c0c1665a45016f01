"""Sequence replay for recurrent learners: transitions stored once, sampled as windows of one episode.

A window is ``T = burn_in + sequence_length`` consecutive steps of one env, starting at a uniformly drawn stored
transition. It never mixes two episodes: the steps after its episode's last one (or past the newest transition)
are padding, zeroed and masked out of every loss. Inside a window a termination has ``discount = 0`` and a
truncation (a time limit) keeps ``gamma``: the final observation it bootstraps from is the true one.

Frame-stack leaves (``frame_keys``) live in a :class:`~softac.buffers.frames.FrameReplayBuffer` beside the ring,
each frame once; a window's ``T + 1`` stacks are rebuilt from the stored frames at sample time, so the memory per
transition stays about one frame whatever the window length.

The recurrent nets read a window as ``T + 1`` inputs ``x_k = (o_k, a_{k-1}, r_{k-1})``: ``o_0`` and then each
step's ``s'``, so that position ``t + 1`` is step ``t``'s next observation (the true final one where the episode
ends) and one recurrent pass gives both the features of s_t (positions ``0..T-1``) and of s'_t (``1..T``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import numpy as np
import torch

from softac.buffers.replay import ReplayBuffer
from softac.config import ConfigError
# (re-exported: what the replay builds for a recurrent encoder is defined by the encoder that reads it)
from softac.nets.recurrent import SequenceInputs, SequenceView  # noqa: F401


@dataclass(frozen=True)
class SequenceSettings:
    """What a recurrent learner asks of its replay."""

    length: int
    """Steps L of a window that carry loss."""
    burn_in: int
    """Steps B before them that only build the recurrent state."""
    state_sizes: dict | None = None
    """Stored start states (``memory_start: stored``): each recurrent layer's name and flat state width."""
    state_source: Callable[[int], torch.Tensor] | None = None
    """``state_source(n_envs)``: the collecting nets' states before the step being stored,
    ``[n_envs, sum(state_sizes)]``."""


@dataclass
class SequenceBatch:
    """A :class:`~softac.buffers.replay.Batch` of ``W`` windows of ``L`` steps, flattened to ``W * L`` rows;
    ``mask`` is 1 on the steps that carry loss (0 on padding)."""

    obs: SequenceView
    action: torch.Tensor    # [W * L, A]
    reward: torch.Tensor    # [W * L]
    next_obs: SequenceView
    discount: torch.Tensor  # [W * L]
    mask: torch.Tensor      # [W * L]
    windows: int
    length: int


class SequenceReplay(ReplayBuffer):
    """The replay ring plus, per slot, its episode, its place in its env's stream, the previous action and reward
    (what the recurrent layers read beside the observation) and optionally the collecting nets' state.

    Each vector step writes one slot per env, env ``i`` at ``pos + i``, so (the capacity being a multiple of the
    number of envs) env ``i``'s consecutive steps are ``n_envs`` slots apart.
    """

    def __init__(self, capacity: int, obs_space: gym.spaces.Dict, action_dim: int, gamma: float, windows: int,
                 settings: SequenceSettings, n_envs: int = 1, device="cpu", seed: int = 0, frame_keys=(),
                 sample_keys=None):
        if capacity < n_envs * (settings.burn_in + settings.length):
            raise ConfigError(f"buffer.capacity={capacity} holds no window of algo.burn_in + algo.sequence_length = "
                              f"{settings.burn_in + settings.length} steps of each of {n_envs} envs; raise it")
        self.SLOT_EXTRA_BYTES = 8 + 8 + 4 * action_dim + 4 + 4 * sum((settings.state_sizes or {}).values())
        frame_keys = tuple(frame_keys)
        vectors = gym.spaces.Dict({k: v for k, v in obs_space.spaces.items() if k not in frame_keys})
        super().__init__(capacity - capacity % n_envs, vectors, action_dim, gamma, windows, device, seed)
        # Its transition ring advances one slot per add as this one does, so a slot here is the same slot there.
        self.frame_store = None
        if frame_keys:
            from softac.buffers.frames import FrameReplayBuffer

            frames = gym.spaces.Dict({k: obs_space[k] for k in frame_keys})
            self.frame_store = FrameReplayBuffer(self.capacity, frames, action_dim, gamma, 1, device, seed, frame_keys,
                                                 n_envs, sample_keys)
        self.settings, self.n_envs, self.windows = settings, n_envs, windows
        self.steps = settings.burn_in + settings.length
        dev = self.device
        self.episode = torch.full((self.capacity,), -1, dtype=torch.long, device=dev)
        self.stream_t = torch.full((self.capacity,), -1, dtype=torch.long, device=dev)
        self.prev_action = torch.zeros((self.capacity, action_dim), device=dev)
        self.prev_reward = torch.zeros(self.capacity, device=dev)
        width = sum((settings.state_sizes or {}).values())
        self.state = torch.zeros((self.capacity, width), device=dev) if width else None
        # Each env's current episode, its stream position, and what its next step's recurrent input reads.
        self._episode = torch.arange(n_envs, dtype=torch.long, device=dev)
        self._next_episode = n_envs
        self._t = torch.zeros(n_envs, dtype=torch.long, device=dev)
        self._prev_action = torch.zeros((n_envs, action_dim), device=dev)
        self._prev_reward = torch.zeros(n_envs, device=dev)
        self._offsets = torch.arange(self.steps, device=dev) * n_envs

    def add(self, obs: dict, action, reward, next_obs: dict, terminated) -> None:
        n = len(reward)
        if n != self.n_envs:
            raise ValueError(f"expected one transition per env ({self.n_envs}), got {n}")
        idx = torch.as_tensor((self.pos + np.arange(n)) % self.capacity, device=self.device)
        if self.state is not None:
            # The collecting nets' state before this step's input: what a window starting here starts from.
            self.state[idx] = self.settings.state_source(n).to(self.device, torch.float32)
        super().add(obs, action, reward, next_obs, terminated)
        if self.frame_store is not None:
            keys = self.frame_store.frame_keys
            self.frame_store.add({k: obs[k] for k in keys}, action, reward, {k: next_obs[k] for k in keys}, terminated)
        self.episode[idx] = self._episode
        self.stream_t[idx] = self._t
        self.prev_action[idx] = self._prev_action
        self.prev_reward[idx] = self._prev_reward
        self._t += 1
        self._prev_action = torch.as_tensor(action, dtype=torch.float32, device=self.device).reshape(n, -1).clone()
        self._prev_reward = torch.as_tensor(reward, dtype=torch.float32, device=self.device).reshape(n).clone()

    def end_episodes(self, done) -> None:
        """The envs ``done`` (terminated or truncated) start a new episode at their next step."""
        for i in np.flatnonzero(np.asarray(done)):
            self._episode[i] = self._next_episode
            self._next_episode += 1
            self._prev_action[i] = 0
            self._prev_reward[i] = 0

    def window_slots(self, start: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The slots ``[W, T]`` of the windows starting at ``start`` and whether each step is one of the start's
        episode (same episode, consecutive in its env's stream: not overwritten, not past the newest step)."""
        idx = (start[:, None] + self._offsets) % self.capacity
        steps = torch.arange(self.steps, device=self.device)
        valid = (self.episode[idx] == self.episode[start][:, None]) & \
                (self.stream_t[idx] == self.stream_t[start][:, None] + steps)
        return idx, valid

    @property
    def frames_per_transition(self) -> float:
        """Frame slots allocated per transition of capacity (about 1: see FrameReplayBuffer); 0 without frames."""
        return self.frame_store.frames_per_transition if self.frame_store is not None else 0.0

    def sample(self, windows: int | None = None) -> SequenceBatch:
        """``windows`` windows (default the learner's) with uniformly drawn starts."""
        w = self.windows if windows is None else windows
        # The frame ring drops its oldest transitions early where episodes are short: starts are drawn from what it
        # holds (a window's later steps are newer, so held too).
        store = self.frame_store
        first, held = (store.start, store.size) if store is not None else (0, self.size)
        start = torch.randint(0, held, (w,), generator=self.generator, device=self.device)
        return self.windows_at((start + first) % self.capacity)

    def windows_at(self, start: torch.Tensor) -> SequenceBatch:
        idx, valid = self.window_slots(start)
        w, t = idx.shape
        keep = valid.float()
        flat = idx.reshape(-1)

        def steps(x: torch.Tensor) -> torch.Tensor:  # [W, T, ...], padding zeroed (never-written slots included)
            y = x[flat].reshape(w, t, *x.shape[1:])
            return torch.where(valid.reshape(w, t, *([1] * (x.dim() - 1))), y, torch.zeros((), dtype=y.dtype))

        obs = {k: torch.cat([self.obs[k][start][:, None], steps(self.next_obs[k])], 1) for k in self.obs}
        if self.frame_store is not None:
            # The stacks of o_0 and of each step's s', rebuilt from the frames in one pass over [W * (T + 1)].
            store = self.frame_store
            newest = torch.cat([store.obs_frame[start][:, None], store.next_frame[idx]], 1).reshape(-1)
            pad = torch.cat([torch.zeros_like(valid[:, :1]), ~valid], 1).reshape(-1)
            for k, v in store.stacks(newest).items():
                v[pad] = 0
                obs[k] = v.view(w, t + 1, *v.shape[1:])
        prev_action = torch.cat([self.prev_action[start][:, None], steps(self.action)], 1)
        prev_reward = torch.cat([self.prev_reward[start][:, None], steps(self.reward)], 1)
        start_state = None
        if self.state is not None:
            parts = self.state[start].split(list(self.settings.state_sizes.values()), dim=1)
            start_state = dict(zip(self.settings.state_sizes, parts))
        inputs = SequenceInputs(obs, prev_action, prev_reward, self.settings.burn_in, start_state)
        b = self.settings.burn_in
        rows = lambda x: x[:, b:].reshape(w * (t - b), *x.shape[2:])
        discount = self.gamma * (1.0 - steps(self.terminated)) * keep
        return SequenceBatch(SequenceView(inputs, "obs"), rows(steps(self.action)), rows(steps(self.reward)),
                             SequenceView(inputs, "next_obs"), rows(discount), rows(keep), w, t - b)

    # -- checkpoints
    def state_dict(self) -> dict:
        n = self.size
        state = super().state_dict()
        state["sequence"] = {
            "episode": self.episode[:n].clone(), "stream_t": self.stream_t[:n].clone(),
            "prev_action": self.prev_action[:n].clone(), "prev_reward": self.prev_reward[:n].clone(),
            "state": self.state[:n].clone() if self.state is not None else None,
            "frames": self.frame_store.state_dict() if self.frame_store is not None else None,
            "envs": {"episode": self._episode.clone(), "next_episode": self._next_episode, "t": self._t.clone(),
                     "prev_action": self._prev_action.clone(), "prev_reward": self._prev_reward.clone()}}
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        seq, n = state["sequence"], state["size"]
        self.episode[:n], self.stream_t[:n] = seq["episode"], seq["stream_t"]
        self.prev_action[:n], self.prev_reward[:n] = seq["prev_action"], seq["prev_reward"]
        if self.state is not None:
            self.state[:n] = seq["state"]
        if self.frame_store is not None:
            self.frame_store.load_state_dict(seq["frames"])
        envs = seq["envs"]
        self._episode, self._next_episode, self._t = envs["episode"].clone(), envs["next_episode"], envs["t"].clone()
        self._prev_action, self._prev_reward = envs["prev_action"].clone(), envs["prev_reward"].clone()
