"""PPO (Schulman et al. 2017): rollouts of n_steps x n_envs, GAE(lambda), epochs of clipped-surrogate minibatches.

The deployable actor carries the observation normaliser, so ``actor.act(raw_obs)`` (evaluation,
video, a loaded checkpoint) normalises with the statistics learned in training.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from softac.algos.common import adam, gradient_step, obs_to_tensor
from softac.buffers.rollout import RolloutBuffer
from softac.config import PPOConfig
from softac.losses.ppo import (clipped_surrogate_loss, diagonal_gaussian_entropy, diagonal_gaussian_log_prob,
                               generalized_advantage_estimate, normalize_advantage, value_loss)
from softac.algos.sac import FUSED_DTYPE
from softac.nets import make_encoder, mlp
from softac.nets.fused import FusedMLP


class RunningMeanStd(nn.Module):
    """Mean and variance of everything seen so far (Chan et al.'s parallel update), kept as buffers."""

    def __init__(self, shape: tuple = ()):
        super().__init__()
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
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

    @torch.no_grad()
    def update_and_normalize(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``update`` then ``forward``; on the CPU in numpy (the same float64 arithmetic, a fraction of the cost)."""
        self.update(obs)
        out = dict(obs)
        for k, rms in self.stats.items():
            if rms.mean.device.type != "cpu":
                out[k] = self(obs)[k]
                continue
            x = (np.asarray(obs[k], np.float64) - rms.mean.numpy()) / np.sqrt(rms.var.numpy() + 1e-8)
            out[k] = torch.from_numpy(np.clip(x, -self.clip, self.clip).astype(np.float32))
        return out

    def forward(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = dict(obs)
        for k, rms in self.stats.items():
            x = (obs[k].double() - rms.mean) / torch.sqrt(rms.var + 1e-8)
            out[k] = x.clamp(-self.clip, self.clip).float()
        return out


class _Fusable(nn.Module):
    """An MLP ``self.net`` that the update can run as one fused node (``use_fused``), env steps as plain layers."""

    fused: FusedMLP | None = None

    def use_fused(self, dtype: torch.dtype | None):
        linears = [m for m in self.net if isinstance(m, nn.Linear)]
        self.fused = None if dtype is None else FusedMLP([m.weight for m in linears], [m.bias for m in linears],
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


class PPO:
    """On-policy: ``act`` samples and remembers; ``observe`` stores the step and, once the rollout is full,
    runs ``n_epochs`` of minibatch updates and returns their metrics."""

    off_policy = False

    def __init__(self, cfg: PPOConfig, obs_space: gym.spaces.Dict, action_dim: int, device="cpu"):
        self.cfg, self.device, self.obs_space = cfg, torch.device(device), obs_space
        self.action_dim = action_dim
        policy = GaussianPolicy(make_encoder(obs_space, cfg.actor_keys), action_dim, cfg.hidden_sizes,
                                cfg.activation, cfg.log_std_init, cfg.tanh_mean)
        self.actor = PPOActor(ObsNormalizer(obs_space, cfg.clip_obs, cfg.normalize_obs), policy).to(self.device)
        self.value = ValueFunction(make_encoder(obs_space, cfg.critic_keys), cfg.hidden_sizes,
                                   cfg.activation).to(self.device)
        policy.use_fused(FUSED_DTYPE[cfg.precision])
        self.value.use_fused(FUSED_DTYPE[cfg.precision])
        self.opt = adam([*policy.parameters(), *self.value.parameters()], cfg.lr)
        self.return_rms = RunningMeanStd().to(self.device)  # of the discounted return, for reward scaling
        self.discounted_return: torch.Tensor | None = None   # [n_envs]
        self.rollout: RolloutBuffer | None = None             # sized on the first step (n_envs)
        self._pending = None                                   # what act() computed for the step observe() stores

    def _rollout(self, n_envs: int) -> RolloutBuffer:
        if self.rollout is None:
            shapes = {k: tuple(s.shape) for k, s in self.obs_space.spaces.items()}
            self.rollout = RolloutBuffer(self.cfg.n_steps, n_envs, shapes, self.action_dim, self.device)
            self.discounted_return = torch.zeros(n_envs, dtype=torch.float64, device=self.device)
        return self.rollout

    def _normalize(self, obs: dict[str, torch.Tensor], update: bool) -> dict[str, torch.Tensor]:
        norm = self.actor.obs_norm
        return {k: v.float() for k, v in (norm.update_and_normalize(obs) if update else norm(obs)).items()}

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor], deterministic: bool = False) -> torch.Tensor:
        """Sample a ~ pi(.|s) for every env (remembering log pi(a|s) and V(s)); the env gets clip(a, -1, 1)."""
        if deterministic:
            return self.actor.act(obs, True)
        x = self._normalize(obs, update=True)
        mean, log_std = self.actor.policy(x)
        action = mean + log_std.exp() * torch.randn_like(mean)
        self._pending = (x, action, diagonal_gaussian_log_prob(mean, log_std, action), self.value(x))
        return action.clamp(-1.0, 1.0)

    def _scale_reward(self, reward: np.ndarray, done: np.ndarray) -> np.ndarray:
        """r / sqrt(Var[R] + eps), R the running discounted return (reset at episode ends), clipped."""
        if not self.cfg.normalize_reward:
            return reward
        ret = self.discounted_return.cpu().numpy()
        ret[:] = ret * self.cfg.gamma + reward
        self.return_rms.update(ret)
        scaled = np.clip(reward / np.sqrt(float(self.return_rms.var) + 1e-8), -self.cfg.clip_reward,
                         self.cfg.clip_reward)
        ret[done] = 0.0
        self.discounted_return.copy_(torch.from_numpy(ret))
        return scaled

    @torch.no_grad()
    def observe(self, tr) -> dict | None:
        rollout = self._rollout(len(tr.reward))
        x, action, log_prob, value = self._pending
        dev = self.device
        reward = self._scale_reward(np.asarray(tr.reward, np.float64), tr.done)
        terminated = torch.as_tensor(tr.terminated, device=dev)
        done = torch.as_tensor(tr.done, device=dev)
        next_value = torch.zeros_like(value)
        truncated = done & ~terminated
        if (tr.done & ~tr.terminated).any():
            # A time limit is not the end of the task: bootstrap from V of the true final observation.
            final = self._normalize(obs_to_tensor(tr.next_obs, dev), update=False)
            next_value = torch.where(truncated, self.value(final), next_value)
        rollout.add(x, action, log_prob, value, reward, terminated, done, next_value)
        if not rollout.full:
            return None
        last_value = self.value(self._normalize(obs_to_tensor(tr.next_obs, dev), update=False))
        with torch.enable_grad():
            metrics = self.update(rollout, last_value)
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
                mean, log_std = self.actor.policy(mb.obs, fused=True)
                log_prob = diagonal_gaussian_log_prob(mean, log_std, mb.action)
                entropy = diagonal_gaussian_entropy(log_std).mean()
                adv = normalize_advantage(mb.advantage) if cfg.normalize_advantage else mb.advantage
                loss_pi = clipped_surrogate_loss(log_prob, mb.old_log_prob, adv, cfg.clip_range)
                loss_v = value_loss(self.value(mb.obs, fused=True), mb.returns, mb.old_value, cfg.clip_range_vf)
                gradient_step(self.opt, loss_pi + cfg.vf_coef * loss_v - cfg.ent_coef * entropy, cfg.max_grad_norm)
                with torch.no_grad():
                    log_ratio = log_prob - mb.old_log_prob
                    sums["approx_kl"] += ((log_ratio.exp() - 1) - log_ratio).mean()  # k3 estimator of KL
                    sums["clip_fraction"] += ((log_ratio.exp() - 1).abs() > cfg.clip_range).float().mean()
                sums["loss_pi"] += loss_pi.detach()
                sums["loss_v"] += loss_v.detach()
                sums["entropy"] += entropy.detach()
                steps += 1
        metrics = {k: v / steps for k, v in sums.items()}
        var_r = returns.var()
        metrics["explained_variance"] = 1 - (returns - rollout.value).var() / var_r if var_r > 0 else var_r
        metrics["updates"] = steps
        return metrics

    # -- checkpoints: the normaliser statistics travel inside the actor's state dict
    def state_dict(self) -> dict:
        return {"actor": self.actor.state_dict(), "value": self.value.state_dict(), "opt": self.opt.state_dict(),
                "return_rms": self.return_rms.state_dict(),
                "discounted_return": self.discounted_return,
                "rollout": self.rollout.state_dict() if self.rollout is not None else None,
                "n_envs": self.rollout.n_envs if self.rollout is not None else 0}

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.value.load_state_dict(state["value"])
        self.opt.load_state_dict(state["opt"])
        self.return_rms.load_state_dict(state["return_rms"])
        if state.get("rollout") is not None:
            self._rollout(state["n_envs"]).load_state_dict(state["rollout"])
            self.discounted_return = state["discounted_return"].to(self.device)
