"""PPO (Schulman et al. 2017): rollouts of n_steps x n_envs, GAE(lambda), epochs of clipped-surrogate minibatches.

The deployable actor carries the observation normaliser, so ``actor.act(raw_obs)`` (evaluation,
video, a loaded checkpoint) normalises with the statistics learned in training.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from softac import fast
from softac.algos.common import adam, check_frames_centred, fast_update, gradient_step
from softac.algos.contract import LearnerBase
from softac.buffers.rollout import RolloutBuffer
from softac.config import PPOConfig
from softac.losses.ppo import (clipped_surrogate_loss, diagonal_gaussian_entropy, diagonal_gaussian_log_prob,
                               generalized_advantage_estimate, normalize_advantage, ratio_diagnostics, value_loss)
from softac.nets import make_encoder, mlp
from softac.schedules import LearnerSchedules


class RunningMeanStd(nn.Module):
    """Mean and variance of everything seen so far (Chan et al.'s parallel update), kept as buffers."""

    def __init__(self, shape: tuple = ()):
        super().__init__()
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    def update(self, x) -> None:
        """Fold in a batch ``[B, *shape]`` (a tensor or an array)."""
        if self.mean.device.type == "cpu":
            # Per env step this runs on a handful of numbers: numpy on views of the buffers costs a few
            # microseconds, where the same dozen torch ops cost ~0.3 ms.
            mean, var, count = self.mean.numpy(), self.var.numpy(), self.count.numpy()
            x = np.asarray(x.cpu() if isinstance(x, torch.Tensor) else x, dtype=np.float64)
        else:
            mean, var, count = self.mean, self.var, self.count
            x = torch.as_tensor(x, device=self.mean.device).double()
        x = x.reshape(-1, *self.mean.shape)
        b = x.shape[0]
        if b == 1:  # one env: the batch mean is the sample, its variance zero
            b_mean, b_var = x[0], 0.0
        else:
            b_mean = x.mean(0)
            b_var = ((x - b_mean) ** 2).mean(0)
        delta, total = b_mean - mean, count + b
        m2 = var * count + b_var * b + delta**2 * count * b / total
        mean += delta * b / total
        var[...] = m2 / total
        count[...] = total


class ObsNormalizer(nn.Module):
    """(x - mean) / sqrt(var + eps), clipped to [-c, c], per float leaf; other leaves (e.g. uint8 images) pass."""

    def __init__(self, space: gym.spaces.Dict, clip: float, enabled: bool = True):
        super().__init__()
        self.clip = clip
        keys = [k for k, s in space.spaces.items() if enabled and np.issubdtype(s.dtype, np.floating)]
        self.stats = nn.ModuleDict({k: RunningMeanStd(tuple(space[k].shape)) for k in keys})

    def update(self, obs: dict[str, torch.Tensor]) -> None:
        for k, rms in self.stats.items():
            rms.update(obs[k])

    def normalize_numpy(self, obs: dict[str, np.ndarray], update: bool) -> dict[str, np.ndarray]:
        """``forward`` (after ``update`` if asked) on numpy arrays, for the rollout's steps: the same float64
        arithmetic as ``forward``, at a fraction of the cost of torch ops on a handful of numbers."""
        if update:
            self.update(obs)
        out = dict(obs)
        for k, rms in self.stats.items():
            mean, var = (rms.mean.numpy(), rms.var.numpy()) if rms.mean.device.type == "cpu" else \
                (rms.mean.cpu().numpy(), rms.var.cpu().numpy())
            x = (np.asarray(obs[k], np.float64) - mean) / np.sqrt(var + 1e-8)
            out[k] = np.clip(x, -self.clip, self.clip).astype(np.float32)
        return out

    def forward(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = dict(obs)
        for k, rms in self.stats.items():
            x = (obs[k].double() - rms.mean) / torch.sqrt(rms.var + 1e-8)
            out[k] = x.clamp(-self.clip, self.clip).float()
        return out


_NUMPY_ACTIVATIONS = {"tanh": np.tanh, "relu": lambda z: np.maximum(z, 0.0, out=z)}


class _Fusable(nn.Module):
    """An MLP ``self.net`` that the update can run as one fused node (``use_fused``), env steps as plain layers
    or, on the CPU, in numpy (``numpy_forward``)."""

    fused: fast.FusedMLP | None = None

    @property
    def numpy_ready(self) -> bool:
        """Whether ``numpy_forward`` computes this net: fp32 weights on the CPU, flat leaves, a numpy activation."""
        from softac.nets import FlatEncoder

        return (isinstance(self.encoder, FlatEncoder) and self.activation in _NUMPY_ACTIVATIONS
                and all(p.device.type == "cpu" and p.dtype == torch.float32 for p in self.net.parameters()))

    def numpy_forward(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The MLP on a rollout step's few rows, in numpy on views of the fp32 weights (which the optimizer and
        ``load_state_dict`` write in place, so the views never go stale). Why: torch spends ~5-10 us per module
        call and op here, numpy ~1 us; this was most of the per-step cost of PPO with one env."""
        keys = self.encoder.keys
        x = np.asarray(obs[keys[0]], np.float32).reshape(len(obs[keys[0]]), -1) if len(keys) == 1 else \
            np.concatenate([np.asarray(obs[k], np.float32).reshape(len(obs[k]), -1) for k in keys], -1)
        layers = self._numpy_layers()
        act = _NUMPY_ACTIVATIONS[self.activation]
        for i, (w_t, b) in enumerate(layers):
            x = x @ w_t + b
            if i < len(layers) - 1:
                x = act(x)
        return x

    def _numpy_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(W^T, b) of each layer as numpy views, rebuilt only if a weight's storage moved (e.g. ``.to()``)."""
        cache = self.__dict__.get("_numpy_cache")
        if cache is None or any(t.data_ptr() != ptr for t, ptr in cache[0]):
            tensors = [t for m in self.net if isinstance(m, nn.Linear) for t in (m.weight, m.bias)]
            views = [t.detach().numpy() for t in tensors]
            cache = ([(t, t.data_ptr()) for t in tensors], [(w.T, b) for w, b in zip(views[::2], views[1::2])])
            self.__dict__["_numpy_cache"] = cache
        return cache[1]

    def use_fused(self, dtype: torch.dtype | None):
        linears = [m for m in self.net if isinstance(m, nn.Linear)]
        self.fused = None if dtype is None else fast.FusedMLP([m.weight for m in linears], [m.bias for m in linears],
                                                              self.activation, dtype)
        return self

    def _net(self, x: torch.Tensor, fused: bool) -> torch.Tensor:
        return self.fused(x) if fused and self.fused is not None else self.net(x)


class GaussianPolicy(_Fusable):
    """pi(a|s) = N(mu(s), diag(sigma^2)) with a state-independent log sigma; mu optionally tanh-squashed."""

    def __init__(self, encoder: nn.Module, action_dim: int, hidden: tuple[int, ...], activation: str,
                 log_std_init: float, tanh_mean: bool):
        super().__init__()
        self.encoder, self.activation = encoder, activation
        self.net = mlp([encoder.out_dim, *hidden, action_dim], activation)
        self.log_std = nn.Parameter(torch.full((action_dim,), float(log_std_init)))
        self.tanh_mean = tanh_mean

    def forward(self, obs, fused: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        mean = self._net(self.encoder(obs), fused)
        if self.tanh_mean:
            mean = torch.tanh(mean)
        return mean, self.log_std.expand_as(mean)


class PPOActor(nn.Module):
    """The deployable policy: normalise the raw observation, then the Gaussian's mean (or a sample), in [-1, 1]."""

    def __init__(self, obs_norm: ObsNormalizer, policy: GaussianPolicy):
        super().__init__()
        self.obs_norm, self.policy = obs_norm, policy

    def act(self, obs, deterministic: bool = False) -> torch.Tensor:
        mean, log_std = self.policy(self.obs_norm(obs))
        action = mean if deterministic else mean + log_std.exp() * torch.randn_like(mean)
        return action.clamp(-1.0, 1.0)


class ValueFunction(_Fusable):
    def __init__(self, encoder: nn.Module, hidden: tuple[int, ...], activation: str):
        super().__init__()
        self.encoder, self.activation = encoder, activation
        self.net = mlp([encoder.out_dim, *hidden, 1], activation)

    def forward(self, obs, fused: bool = False) -> torch.Tensor:
        return self._net(self.encoder(obs), fused).squeeze(-1)


class PPOLearner(LearnerBase):
    """On-policy: ``act`` samples and remembers; ``observe`` stores the step and, once the rollout is full,
    runs ``n_epochs`` of minibatch updates and returns their metrics."""

    off_policy = False

    def __init__(self, cfg: PPOConfig, obs_space: gym.spaces.Dict, action_dim: int, device="cpu"):
        self.cfg, self.device, self.obs_space = cfg, torch.device(device), obs_space
        self.action_dim = action_dim
        check_frames_centred(cfg, obs_space)
        policy = GaussianPolicy(make_encoder(obs_space, cfg.actor_keys, cfg), action_dim, cfg.hidden_sizes,
                                cfg.activation, cfg.log_std_init, cfg.tanh_mean)
        self.actor = PPOActor(ObsNormalizer(obs_space, cfg.clip_obs, cfg.normalize_obs), policy).to(self.device)
        self.value = ValueFunction(make_encoder(obs_space, cfg.critic_keys, cfg), cfg.hidden_sizes,
                                   cfg.activation).to(self.device)
        dtype = fast.fused_dtype(cfg, self.device)
        policy.use_fused(dtype)
        self.value.use_fused(dtype)
        self._numpy = policy.numpy_ready and self.value.numpy_ready  # the rollout's forward passes in numpy
        self.opt = adam([*policy.parameters(), *self.value.parameters()], cfg.lr)
        self.schedules = LearnerSchedules(cfg.lr_schedule, cfg.lr_floor, {"lr": (self.opt, cfg.lr)})  # (the loop's)
        # State-vector tasks on the fused path take the single-source minibatch step (softac.algos.ppo_step); None
        # runs _minibatch_step through the nets' modules.
        self._step = fast_update(self)
        self.return_rms = RunningMeanStd().to(self.device)  # of the discounted return, for reward scaling
        self.discounted_return: np.ndarray | None = None     # [n_envs], float64
        self.rollout: RolloutBuffer | None = None             # sized on the first step (n_envs)
        self._pending = None                                   # what act() computed for the step observe() stores

    def _rollout(self, n_envs: int) -> RolloutBuffer:
        if self.rollout is None:
            shapes = {k: tuple(s.shape) for k, s in self.obs_space.spaces.items()}
            frames = {k: torch.uint8 for k, s in self.obs_space.spaces.items() if s.dtype == np.uint8}
            self.rollout = RolloutBuffer(self.cfg.n_steps, n_envs, shapes, self.action_dim, self.device, frames)
            self.discounted_return = np.zeros(n_envs)
        return self.rollout

    # -- the rollout's steps run in numpy: a step's work is a few small ops, each ~1 us in numpy against
    # ~5-10 us in torch, which made the per-step overhead most of PPO's time with one env (docs/notes/benchmarks-log-2026-12.md).
    def _policy_step(self, x: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """mu(s) and log sigma of the normalised observation, as numpy arrays."""
        policy = self.actor.policy
        if self._numpy:
            mean = policy.numpy_forward(x)
            return (np.tanh(mean) if policy.tanh_mean else mean), policy.log_std.detach().numpy()
        with torch.no_grad():
            mean, log_std = policy(self._as_tensors(x))
        return mean.numpy(force=True), log_std[0].numpy(force=True)

    def _value_step(self, x: dict[str, np.ndarray]) -> np.ndarray:
        if self._numpy:
            return self.value.numpy_forward(x)[:, 0]
        with torch.no_grad():
            return self.value(self._as_tensors(x)).numpy(force=True)

    def _as_tensors(self, x: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        # As the rollout stores them: uint8 frames stay uint8 (the CNN scales them), every other leaf float32.
        as_stored = lambda t: t if t.dtype == torch.uint8 else t.float()
        return {k: as_stored(torch.as_tensor(v, device=self.device)) for k, v in x.items()}

    def act(self, obs: dict[str, torch.Tensor], deterministic: bool = False) -> torch.Tensor:
        """Sample a ~ pi(.|s) for every env (remembering log pi(a|s) and V(s)); the env gets clip(a, -1, 1)."""
        if deterministic:
            with torch.no_grad():
                return self.actor.act(obs, True)
        x = self.actor.obs_norm.normalize_numpy({k: v.numpy(force=True) for k, v in obs.items()}, update=True)
        mean, log_std = self._policy_step(x)
        eps = torch.randn(mean.shape).numpy()  # torch's generator, which checkpoints carry
        action = (mean + np.exp(log_std) * eps).astype(np.float32)
        log_prob = diagonal_gaussian_log_prob(mean, log_std, action).astype(np.float32)
        self._pending = (x, action, log_prob, self._value_step(x).astype(np.float32))
        return torch.from_numpy(np.clip(action, -1.0, 1.0))

    def _scale_reward(self, reward: np.ndarray, done: np.ndarray) -> np.ndarray:
        """r / sqrt(Var[R] + eps), R the running discounted return (reset at episode ends), clipped."""
        if not self.cfg.normalize_reward:
            return reward
        ret = self.discounted_return
        ret[:] = ret * self.cfg.gamma + reward
        self.return_rms.update(ret)
        scaled = np.clip(reward / np.sqrt(float(self.return_rms.var) + 1e-8), -self.cfg.clip_reward,
                         self.cfg.clip_reward)
        ret[done] = 0.0
        return scaled

    @torch.no_grad()
    def observe(self, tr) -> dict | None:
        rollout = self._rollout(len(tr.reward))
        x, action, log_prob, value = self._pending
        reward = self._scale_reward(np.asarray(tr.reward, np.float64), tr.done)
        truncated = tr.done & ~tr.terminated
        next_value = np.zeros_like(value)
        if truncated.any():
            # A time limit is not the end of the task: bootstrap from V of the true final observation.
            final = self.actor.obs_norm.normalize_numpy(tr.next_obs, update=False)
            next_value = np.where(truncated, self._value_step(final), next_value)
        rollout.add(x, action, log_prob, value, reward, tr.terminated, tr.done, next_value)
        if not rollout.full:
            return None
        last = self._value_step(self.actor.obs_norm.normalize_numpy(tr.next_obs, update=False))
        with torch.enable_grad():
            metrics = self.update(rollout, torch.as_tensor(last, dtype=torch.float32, device=self.device))
        rollout.clear()
        return metrics

    def update(self, rollout: RolloutBuffer, last_value: torch.Tensor) -> dict:
        """GAE over the rollout, then ``n_epochs`` passes of shuffled minibatches of the combined loss
        L = -L^CLIP + c1 L^VF - c2 H[pi]."""
        cfg = self.cfg
        next_value = rollout.bootstrapped_next_value(last_value)
        advantage, returns = generalized_advantage_estimate(rollout.reward, rollout.value, next_value,
                                                            rollout.terminated, rollout.done, cfg.gamma,
                                                            cfg.gae_lambda)
        sums = {"loss_pi": 0.0, "loss_v": 0.0, "entropy": 0.0, "approx_kl": 0.0, "clip_fraction": 0.0}
        steps = 0
        for _ in range(cfg.n_epochs):
            for mb in rollout.minibatches(cfg.batch_size, advantage, returns):
                step = self._step(mb) if self._step is not None else self._minibatch_step(mb)
                for k in sums:
                    sums[k] += step[k]
                steps += 1
        metrics = {k: v / steps for k, v in sums.items()}
        var_r = returns.var()
        metrics["explained_variance"] = 1 - (returns - rollout.value).var() / var_r if var_r > 0 else var_r
        metrics["updates"] = steps
        return metrics

    def _minibatch_step(self, mb) -> dict[str, torch.Tensor]:
        """One gradient step of L = -L^CLIP + c1 L^VF - c2 H[pi] through autograd (the reference path)."""
        cfg = self.cfg
        mean, log_std = self.actor.policy(mb.obs, fused=True)
        log_prob = diagonal_gaussian_log_prob(mean, log_std, mb.action)
        entropy = diagonal_gaussian_entropy(log_std).mean()
        adv = normalize_advantage(mb.advantage) if cfg.normalize_advantage else mb.advantage
        loss_pi = clipped_surrogate_loss(log_prob, mb.old_log_prob, adv, cfg.clip_range)
        loss_v = value_loss(self.value(mb.obs, fused=True), mb.returns, mb.old_value, cfg.clip_range_vf)
        gradient_step(self.opt, loss_pi + cfg.vf_coef * loss_v - cfg.ent_coef * entropy, cfg.max_grad_norm)
        with torch.no_grad():
            return {"loss_pi": loss_pi.detach(), "loss_v": loss_v.detach(), "entropy": entropy.detach(),
                    **ratio_diagnostics(log_prob - mb.old_log_prob, cfg.clip_range)}

    @staticmethod
    def planned_updates(cfg) -> int:
        """Its minibatch steps: n_epochs passes of ceil(rollout / batch_size) minibatches per whole rollout."""
        a, per_rollout = cfg.algo, cfg.algo.n_steps * cfg.env.n_envs
        return cfg.run.total_steps // per_rollout * a.n_epochs * -(-per_rollout // a.batch_size)

    def compile_update(self, total_updates: int | None = None) -> bool:
        """Compile the fast path's minibatch step as ``algo.compile`` says (``softac.fast.compile_update``)."""
        return fast.compile_update(self._step, self.cfg.compile, total_updates)

    # -- checkpoints: the normaliser statistics travel inside the actor's state dict
    def state_dict(self) -> dict:
        return {"actor": self.actor.state_dict(), "value": self.value.state_dict(), "opt": self.opt.state_dict(),
                "return_rms": self.return_rms.state_dict(),
                "discounted_return": None if self.discounted_return is None else torch.from_numpy(self.discounted_return.copy()),
                "rollout": self.rollout.state_dict() if self.rollout is not None else None,
                "n_envs": self.rollout.n_envs if self.rollout is not None else 0}

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.value.load_state_dict(state["value"])
        self.opt.load_state_dict(state["opt"])
        self.return_rms.load_state_dict(state["return_rms"])
        if state.get("rollout") is not None:
            self._rollout(state["n_envs"]).load_state_dict(state["rollout"])
            self.discounted_return = state["discounted_return"].cpu().numpy().astype(np.float64)
