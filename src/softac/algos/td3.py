"""TD3 (Fujimoto et al. 2018), and DDPG (Lillicrap et al. 2016) as its setting with one critic, no
target smoothing and no delay (``n_critics=1, target_noise=0, policy_delay=1``)."""

from __future__ import annotations

import copy

import gymnasium as gym
import torch

from softac import fast
from softac.algos.common import adam, check_frames_centred, fast_update, frozen, gradient_step
from softac.algos.contract import LearnerBase, encoder_keys
from softac.config import TD3Config
from softac.losses.sac import aggregate, critic_loss, polyak_
from softac.losses.td3 import clipped_double_q_target, deterministic_policy_loss, target_policy_smoothing
from softac.noise import make_noise
from softac.nets import DeterministicActor, QEnsemble, make_encoder
from softac.schedules import LearnerSchedules


class TD3Learner(LearnerBase):
    """Deterministic actor mu, N critics, targets for both, delayed actor updates, exploration noise."""

    def __init__(self, cfg: TD3Config, obs_space: gym.spaces.Dict, action_dim: int, device="cpu"):
        self.cfg, self.device = cfg, torch.device(device)
        check_frames_centred(cfg, obs_space)
        self.actor = DeterministicActor(make_encoder(obs_space, cfg.actor_keys, cfg), action_dim, cfg.hidden_sizes,
                                        cfg.activation).to(self.device)
        self.critic = QEnsemble(make_encoder(obs_space, cfg.critic_keys, cfg), action_dim, cfg.hidden_sizes,
                                cfg.n_critics, cfg.activation).to(self.device)
        dtype = fast.fused_dtype(cfg, self.device)
        self.actor.use_fused(dtype)
        self.critic.use_fused(dtype)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = adam(self.actor.parameters(), cfg.lr_actor)
        self.critic_opt = adam(self.critic.parameters(), cfg.lr_critic)
        self.noise = make_noise(cfg, action_dim, self.device)
        # What moves over the run (softac.schedules, set by the loop): both learning rates, the noise's sigma.
        self.schedules = LearnerSchedules(
            cfg.lr_schedule, cfg.lr_floor, {"lr_actor": (self.actor_opt, cfg.lr_actor),
                                            "lr_critic": (self.critic_opt, cfg.lr_critic)},
            cfg.exploration_schedule, ("exploration_sigma", cfg.exploration_sigma, cfg.exploration_end,
                                       lambda value: setattr(self.noise, "sigma", value)))
        self.critic_updates = 0
        self.actor_updates = 0
        self._loss_pi = torch.zeros((), device=self.device)  # reported between delayed actor steps
        self._online = [*self.actor.parameters(), *self.critic.parameters()]
        self._target = [*self.actor_target.parameters(), *self.critic_target.parameters()]
        # State-vector tasks on the fused path take the pure steps (softac.algos.td3_step), eager or compiled.
        self._step = fast_update(self)
        self.pure_step = self._step is not None  # whether update() goes through it

    def read_keys(self) -> tuple[str, ...] | None:
        return encoder_keys(self.actor, self.critic)

    def compile_update(self, total_updates: int | None = None) -> bool:
        """Compile the pure steps as ``algo.compile`` says (``softac.fast.compile_update``)."""
        return fast.compile_update(self._step, self.cfg.compile, total_updates)

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor], deterministic: bool = False) -> torch.Tensor:
        """Training actions: clip(mu(s) + noise, -1, 1); ``deterministic`` gives mu(s)."""
        action = self.actor.act(obs)
        if deterministic:
            return action
        return (action + self.noise.sample(action.shape[0])).clamp(-1.0, 1.0)

    def observe(self, transition) -> None:
        """The noise state restarts with each episode (OU noise carries over steps, not episodes)."""
        self.noise.reset(transition.done)
        return None

    def update(self, batch) -> dict[str, torch.Tensor]:
        """One critic step; every ``policy_delay`` critic steps also an actor step and the Polyak step."""
        self.critic_updates += 1
        actor_step = self.critic_updates % self.cfg.policy_delay == 0
        metrics = (self._step if self.pure_step else self._update)(batch, actor_step)
        if actor_step:
            self._loss_pi = metrics.pop("loss_pi")
            self.actor_updates += 1
        return {**metrics, "loss_pi": self._loss_pi}

    def _update(self, batch, actor_step: bool) -> dict[str, torch.Tensor]:
        """The algorithm box through the nets' modules and autograd (image encoders; the reference the pure steps
        are tested against)."""
        cfg = self.cfg
        # (bf16 lives inside the fused MLP kernels, as in SAC: every loss below is computed in fp32.)
        # Critics: minimise J_Q toward y = r + gamma (1 - d) min_i Q_targ,i(s', clip(mu_targ(s') + clip(eps)))
        with torch.no_grad():
            next_action = self.actor_target(batch.next_obs)
            if cfg.target_noise > 0:
                noise = cfg.target_noise * torch.randn_like(next_action)
                next_action = target_policy_smoothing(next_action, noise, cfg.target_noise_clip)
            next_q = aggregate(self.critic_target(batch.next_obs, next_action), cfg.aggregation)
            y = clipped_double_q_target(batch.reward, batch.discount, next_q)
        q = self.critic(batch.obs, batch.action)
        loss_q = critic_loss(q, y)
        gradient_step(self.critic_opt, loss_q)
        metrics = {"loss_q": loss_q.detach(), "q": q.detach().mean()}
        if actor_step:
            # Actor: ascend Q_1(s, mu(s)), gradients through the action only.
            with frozen(self.critic):
                q_pi = self.critic(batch.obs, self.actor(batch.obs))[0]
            loss_pi = deterministic_policy_loss(q_pi)
            gradient_step(self.actor_opt, loss_pi)
            metrics["loss_pi"] = loss_pi.detach()
            polyak_(self._target, self._online, cfg.tau)
        return metrics

    # -- checkpoints: state dicts of tensors and plain numbers only (loaded with weights_only=True)
    def state_dict(self) -> dict:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "actor_target": self.actor_target.state_dict(), "critic_target": self.critic_target.state_dict(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "noise": self.noise.state_dict(), "critic_updates": self.critic_updates,
                "actor_updates": self.actor_updates, "loss_pi": self._loss_pi.clone()}

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.noise.load_state_dict(state["noise"])
        self.critic_updates, self.actor_updates = state["critic_updates"], state["actor_updates"]
        self._loss_pi = state["loss_pi"].to(self.device)
