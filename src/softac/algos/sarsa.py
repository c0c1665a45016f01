"""Linear semi-gradient SARSA on one-hot binned states: report 002's "feature association" learner.

Each state dimension is cut into ``bins`` bins; the joint bin is a one-hot feature vector x(s) of
``bins^dims`` entries; Q(s, a) = w_a . x(s), one weight vector per discrete action; the discrete
actions are a grid of continuous controls in [-1, 1]. Because x(s) is one-hot, w_a . x(s) is the
single weight w[index(s), a] and the gradient step touches only that weight: the table is exact,
and its size is stated (and checked against ``max_memory_mb``) before anything is allocated.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from softac.algos.contract import LearnerBase
from softac.config import ConfigError, SARSAConfig
from softac.nets.encoders import FlatEncoder, resolve_keys


def sarsa_td_error(q_sa: torch.Tensor, reward: torch.Tensor, discount: torch.Tensor,
                   q_next: torch.Tensor) -> torch.Tensor:
    """delta = R + gamma (1 - term) q(S', A', w) - q(S, A, w)   (Sutton & Barto eq. 10.1, semi-gradient SARSA).

    The update is then w <- w + alpha delta grad_w q(S, A, w) = w + alpha delta x(S) for the taken action A.
    """
    return reward + discount * q_next - q_sa


class Discretizer(nn.Module):
    """The discretisation wrapper: the chosen leaves, flattened, each dimension binned over [low, high]
    (values outside go to the edge bins), the bin indices combined into one index of the one-hot x(s)."""

    def __init__(self, space: gym.spaces.Dict, keys, bins: int, low=None, high=None):
        super().__init__()
        self.encoder = FlatEncoder(space, resolve_keys(space, keys))
        dims = self.encoder.out_dim
        space_low = np.concatenate([np.asarray(space[k].low, np.float64).ravel() for k in self.encoder.keys])
        space_high = np.concatenate([np.asarray(space[k].high, np.float64).ravel() for k in self.encoder.keys])
        lo = self._edges("obs_low", low, space_low, dims)
        hi = self._edges("obs_high", high, space_high, dims)
        if np.any(hi <= lo):
            raise ConfigError(f"algo.obs_high must exceed algo.obs_low in every dimension; got {lo.tolist()} / {hi.tolist()}")
        self.bins, self.dims = bins, dims
        self.register_buffer("low", torch.as_tensor(lo, dtype=torch.float64))
        self.register_buffer("high", torch.as_tensor(hi, dtype=torch.float64))
        self.register_buffer("radix", torch.as_tensor([bins ** i for i in range(dims)], dtype=torch.long))

    @staticmethod
    def _edges(name: str, given, from_space: np.ndarray, dims: int) -> np.ndarray:
        if given is None:
            if not np.all(np.isfinite(from_space)):
                unbounded = np.flatnonzero(~np.isfinite(from_space)).tolist()
                raise ConfigError(f"algo.{name}: state dims {unbounded} are unbounded in the observation space; "
                                  f"give algo.obs_low and algo.obs_high ({dims} values each)")
            return from_space
        if len(given) != dims:
            raise ConfigError(f"algo.{name}: expected {dims} values (one per state dimension), got {len(given)}")
        return np.asarray(given, np.float64)

    @property
    def n_features(self) -> int:
        return self.bins ** self.dims

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """index(s): ``[B]`` long, in [0, bins^dims)."""
        x = self.encoder(obs).double()
        b = ((x - self.low) / (self.high - self.low) * self.bins).floor().long().clamp(0, self.bins - 1)
        return (b * self.radix).sum(-1)


class LinearQActor(nn.Module):
    """Q(s, .) = W^T x(s) for the discrete action set; ``act`` maps the chosen action to its continuous control."""

    def __init__(self, discretizer: Discretizer, controls: torch.Tensor, init_q: float):
        super().__init__()
        self.discretizer = discretizer
        self.register_buffer("controls", controls)  # [n_actions, A]
        self.register_buffer("weight", torch.full((discretizer.n_features, controls.shape[0]), float(init_q)))
        self.register_buffer("epsilon", torch.tensor(1.0))

    def q(self, index: torch.Tensor) -> torch.Tensor:
        """``[B, n_actions]``: w . x(s) with x(s) one-hot at ``index``."""
        return self.weight[index]

    def choose(self, index: torch.Tensor, epsilon: float) -> torch.Tensor:
        """epsilon-greedy over Q (ties broken at random), ``[B]`` action indices."""
        q = self.q(index)
        best = q == q.max(-1, keepdim=True).values
        greedy = torch.multinomial(best.float(), 1).squeeze(-1)
        explore = torch.rand(q.shape[0], device=q.device) < epsilon
        return torch.where(explore, torch.randint(0, q.shape[1], greedy.shape, device=q.device), greedy)

    def act(self, obs, deterministic: bool = True) -> torch.Tensor:
        index = self.discretizer(obs)
        a = self.q(index).argmax(-1) if deterministic else self.choose(index, float(self.epsilon))
        return self.controls[a]


class SARSALearner(LearnerBase):
    """On-policy, one step at a time: ``observe`` updates w with the action the policy takes next."""

    off_policy = False

    def __init__(self, cfg: SARSAConfig, obs_space: gym.spaces.Dict, action_dim: int, device="cpu"):
        self.cfg, self.device = cfg, torch.device(device)
        dims = FlatEncoder(obs_space, resolve_keys(obs_space, cfg.obs_keys)).out_dim
        n_actions = cfg.action_bins ** action_dim
        n_weights = cfg.bins ** dims * n_actions  # exact integers: a huge setting cannot overflow here
        self.table_bytes = 4 * n_weights
        if self.table_bytes > cfg.max_memory_mb * 2**20:
            raise ConfigError(f"algo.bins: {cfg.bins} bins over {dims} state dims is {cfg.bins}^{dims} = "
                              f"{_sci(cfg.bins ** dims)} features x {n_actions} actions = "
                              f"{_size(self.table_bytes)}, over algo.max_memory_mb={cfg.max_memory_mb:g}; "
                              f"use fewer bins, fewer algo.obs_keys or fewer algo.action_bins")
        disc = Discretizer(obs_space, cfg.obs_keys, cfg.bins, cfg.obs_low, cfg.obs_high)
        levels = torch.linspace(-1.0, 1.0, cfg.action_bins)
        controls = torch.cartesian_prod(*[levels] * action_dim).reshape(n_actions, action_dim)
        self.actor = LinearQActor(disc, controls, cfg.init_q).to(self.device)
        self.dims, self.n_actions = disc.dims, n_actions
        self.steps = 0
        self._taken: tuple | None = None      # (index(S), A) of the step in flight
        self._next: tuple | None = None       # (A', keep): A' chosen in the update, kept where the episode goes on

    @staticmethod
    def planned_updates(cfg) -> int:
        """One update of w per vector env step."""
        return -(-cfg.run.total_steps // cfg.env.n_envs)

    def summary(self) -> str:
        return (f"sarsa: {self.cfg.bins} bins ^ {self.dims} state dims = {self.cfg.bins ** self.dims} one-hot features "
                f"x {self.n_actions} actions = {_size(self.table_bytes)} of weights")

    @property
    def epsilon(self) -> float:
        c = self.cfg
        frac = min(1.0, self.steps / c.epsilon_decay_steps)
        return c.epsilon_start + frac * (c.epsilon_end - c.epsilon_start)

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor], deterministic: bool = False) -> torch.Tensor:
        if deterministic:
            return self.actor.act(obs, True)
        index = self.actor.discretizer(obs)
        a = self.actor.choose(index, self.epsilon)
        if self._next is not None:
            # SARSA is on-policy: where the episode went on, take the A' the last update bootstrapped from.
            a_next, keep = self._next
            a = torch.where(keep, a_next, a)
        self._taken = (index, a)
        return self.actor.controls[a]

    @torch.no_grad()
    def observe(self, tr) -> dict:
        """w[S, A] += alpha (R + gamma (1 - term) w[S', A'] - w[S, A]), A' ~ epsilon-greedy(S')."""
        index, a = self._taken
        dev = self.device
        self.steps += len(tr.reward)
        self.actor.epsilon.fill_(self.epsilon)
        next_index = self.actor.discretizer({k: torch.as_tensor(v, device=dev) for k, v in tr.next_obs.items()})
        a_next = self.actor.choose(next_index, self.epsilon)
        w = self.actor.weight
        reward = torch.as_tensor(tr.reward, dtype=torch.float32, device=dev)
        discount = self.cfg.gamma * (1.0 - torch.as_tensor(tr.terminated, dtype=torch.float32, device=dev))
        delta = sarsa_td_error(w[index, a], reward, discount, w[next_index, a_next])
        w.index_put_((index, a), self.cfg.lr * delta, accumulate=True)
        self._next = (a_next, ~torch.as_tensor(tr.done, device=dev))
        return {"loss_td": 0.5 * delta.pow(2).mean(), "epsilon": torch.tensor(self.epsilon), "updates": 1}

    def state_dict(self) -> dict:
        return {"actor": self.actor.state_dict(), "steps": self.steps,
                "next": None if self._next is None else [t.clone() for t in self._next]}

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.steps = state["steps"]
        self._next = None if state["next"] is None else tuple(t.to(self.device) for t in state["next"])


def _sci(n: int) -> str:
    """An exact integer, briefly: 1000 stays 1000, 10**24 becomes 1.00e+24. Works past float's range and past
    Python's 4,300-digit limit on int-to-str (3 bins over a 64x64 frame's 16k dims is 3^16384)."""
    if n < 10 ** 9:
        return str(n)
    e = int(math.log10(n))
    e += n >= 10 ** (e + 1)  # log10's float rounding, either way
    e -= n < 10 ** e
    return f"{n // 10 ** (e - 2) / 100:.2f}e+{e}"


def _size(n_bytes: int) -> str:
    units = ("B", "kB", "MB", "GB", "TB")
    for i, unit in enumerate(units):
        if n_bytes < 1024 ** (i + 1) or unit == "TB":
            return f"{n_bytes / 1024 ** i:.3g} {unit}" if n_bytes < 1024 ** 6 else f"{_sci(n_bytes // 1024 ** 4)} TB"
    raise AssertionError
