"""Hindsight experience replay (Andrychowicz et al. 2017): goals relabelled when a batch is sampled.

A transition ``(s || g, a, r, s' || g)`` of an episode is replayed with a goal ``g'`` the agent
actually achieved in that same episode, and the reward and termination are recomputed for ``g'``:

    r' = compute_reward(achieved(s'), g') + r_free,
    terminated' = crashed or (terminate_on_success and is_success(achieved(s'), g')),

where ``r_free = r - compute_reward(achieved(s'), g)`` is the goal-free part of the stored reward
(highway-env's collision penalty) and ``crashed`` a termination that was not a success. Strategies
for the step ``t'`` whose achieved goal ``achieved(s'_{t'})`` becomes ``g'`` (the episode is
``[start, end]``, the transition is at ``t``):

    future:  t' ~ U{t, ..., end}        final:  t' = end        episode:  t' ~ U{start, ..., end}

A fraction ``k / (k + 1)`` of every batch is relabelled (k sampled goals per real goal). Only
transitions of finished episodes that are still wholly in the buffer are sampled, so no goal ever
comes from past an episode's end, from another env's episode or from an overwritten slot.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from softac.buffers.replay import Batch, ReplayBuffer
from softac.config import ConfigError
from softac.envs.goal import GoalSpec, check_goal_leaves, goal_spec_of  # noqa: F401  (goal_spec_of re-exported)

STRATEGIES = ("future", "final", "episode")
REJECTION_ROUNDS = 64  # redraws of transitions from unfinished episodes; they are a small part of a full buffer


class HindsightReplayBuffer(ReplayBuffer):
    """A :class:`ReplayBuffer` over ``n_envs`` envs stepped together, with episode bounds per transition.

    Slot layout: the transition of env ``i`` at collection step ``t`` lives at ``(t % T) * n_envs + i``
    with ``T = capacity // n_envs``, so each ``add`` of the n envs' transitions is one contiguous block
    (the parent's ring) and one env's episode is a stride-``n_envs`` run of slots.
    """

    SLOT_EXTRA_BYTES = 4 + 4 + 8 + 8 + 8  # reward_free, crashed, step_of, ep_start, ep_end

    def __init__(self, capacity: int, obs_space: gym.spaces.Dict, action_dim: int, gamma: float, batch_size: int,
                 goal: GoalSpec, strategy: str = "future", k: int = 4, n_envs: int = 1, device="cpu", seed: int = 0):
        if strategy not in STRATEGIES:
            raise ConfigError(f"buffer.her_strategy: {strategy!r} is not valid; expected one of {', '.join(STRATEGIES)}")
        check_goal_leaves(obs_space)
        if capacity < n_envs:
            raise ConfigError(f"buffer.capacity: {capacity} is smaller than env.n_envs = {n_envs}")
        self.n_envs, self.T = n_envs, capacity // n_envs
        super().__init__(self.T * n_envs, obs_space, action_dim, gamma, batch_size, device, seed)
        self.goal, self.strategy, self.k = goal, strategy, k
        C, dev = self.capacity, self.device
        self.reward_free = torch.zeros(C, device=dev)       # r - compute_reward(achieved', g)
        self.crashed = torch.zeros(C, device=dev)           # terminated, and not by success
        self.step_of = torch.zeros(C, dtype=torch.long, device=dev)    # collection step t of the slot
        self.ep_start = torch.zeros(C, dtype=torch.long, device=dev)   # t of the episode's first transition
        self.ep_end = torch.full((C,), -1, dtype=torch.long, device=dev)  # t of its last one; -1 while running
        self.t = 0                                             # collection steps added so far
        self.cur_start = np.zeros(n_envs, dtype=np.int64)      # t where each env's running episode began

    # -- writing
    def add(self, obs: dict, action, reward, next_obs: dict, terminated) -> None:
        if len(reward) != self.n_envs:
            raise ValueError(f"hindsight buffer built for {self.n_envs} envs got {len(reward)} transitions")
        sl = slice(self.pos, self.pos + self.n_envs)
        super().add(obs, action, reward, next_obs, terminated)
        achieved, desired = self.next_obs["achieved_goal"][sl], self.next_obs["desired_goal"][sl]
        success = self.goal.is_success(achieved, desired).float()
        self.reward_free[sl] = self.reward[sl] - self.goal.compute_reward(achieved, desired)
        # A termination the goal does not explain (a crash) stays a termination under every goal.
        self.crashed[sl] = self.terminated[sl] * (1 - success) if self.goal.terminate_on_success else self.terminated[sl]
        self.step_of[sl] = self.t
        self.ep_start[sl] = torch.as_tensor(self.cur_start, device=self.device)
        self.ep_end[sl] = -1
        self.t += 1

    def end_episodes(self, done) -> None:
        """Close the episodes of the envs flagged in ``done`` (terminated or truncated) at the last added step."""
        last = self.t - 1
        for i in np.flatnonzero(np.asarray(done)):
            steps = np.arange(self.cur_start[i], last + 1)
            steps = steps[steps > last - self.T]  # an episode longer than the ring keeps only its tail
            self.ep_end[torch.as_tensor(self._slot(steps, i), device=self.device)] = last
            self.cur_start[i] = last + 1

    def _slot(self, t, env):
        return (t % self.T) * self.n_envs + env

    # -- sampling
    def _valid(self, idx: torch.Tensor) -> torch.Tensor:
        """Finished episodes whose first transition is still in the ring (none of it overwritten)."""
        return (self.ep_end[idx] >= 0) & (self.ep_start[idx] > self.t - 1 - self.T)

    def sample(self, batch_size: int | None = None) -> Batch:
        """``batch_size`` transitions; the first ``round(B k / (k + 1))`` with hindsight goals."""
        B = batch_size or self.batch_size
        idx = torch.randint(0, self.size, (B,), generator=self.generator, device=self.device)
        valid = self._valid(idx)
        for _ in range(REJECTION_ROUNDS):
            bad = ~valid
            if not bool(bad.any()):
                break
            idx[bad] = torch.randint(0, self.size, (int(bad.sum()),), generator=self.generator, device=self.device)
            valid = self._valid(idx)
        out = self.gather(idx, self._out if B == self.batch_size else self._alloc(B))
        # Rows still from running episodes (early on, before any episode ended) keep their real goal.
        relabel = valid & (torch.arange(B, device=self.device) < round(B * self.k / (self.k + 1)))
        rows = relabel.nonzero().squeeze(1)
        if len(rows):
            self._relabel(out, idx[rows], rows)
        out.discount.mul_(-self.gamma).add_(self.gamma)  # gamma * (1 - terminated)
        return out

    def _goal_steps(self, idx: torch.Tensor) -> torch.Tensor:
        """The step t' whose achieved goal becomes the new goal, per the strategy."""
        t, start, end = self.step_of[idx], self.ep_start[idx], self.ep_end[idx]
        if self.strategy == "final":
            return end
        lo = t if self.strategy == "future" else start
        u = torch.rand(len(idx), generator=self.generator, device=self.device)
        return lo + (u * (end - lo + 1).float()).long().clamp_max_(end - lo)

    def _relabel(self, out: Batch, idx: torch.Tensor, rows: torch.Tensor) -> None:
        goal_idx = self._slot(self._goal_steps(idx), idx % self.n_envs)
        goal = self.next_obs["achieved_goal"][goal_idx]
        achieved = out.next_obs["achieved_goal"][rows]
        out.obs["desired_goal"][rows] = goal
        out.next_obs["desired_goal"][rows] = goal
        out.reward[rows] = self.goal.compute_reward(achieved, goal) + self.reward_free[idx]
        terminated = self.crashed[idx]
        if self.goal.terminate_on_success:
            terminated = torch.maximum(terminated, self.goal.is_success(achieved, goal).float())
        out.discount[rows] = terminated

    # -- checkpoints
    def state_dict(self) -> dict:
        n = self.size
        return {**super().state_dict(), "reward_free": self.reward_free[:n].clone(), "crashed": self.crashed[:n].clone(),
                "step_of": self.step_of[:n].clone(), "ep_start": self.ep_start[:n].clone(),
                "ep_end": self.ep_end[:n].clone(), "t": self.t, "cur_start": torch.as_tensor(self.cur_start)}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        n = state["size"]
        for key in ("reward_free", "crashed", "step_of", "ep_start", "ep_end"):
            getattr(self, key)[:n] = state[key]
        self.t, self.cur_start = state["t"], state["cur_start"].numpy().copy()
