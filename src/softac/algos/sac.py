"""Soft Actor-Critic (Haarnoja et al. 2018): one update reads like the paper's algorithm box."""

from __future__ import annotations

import copy
import dataclasses
import math

import gymnasium as gym
import torch

from softac import fast
from softac.algos.common import (adam, check_frames_centred, fast_update, frozen, gradient_step,
                                 simultaneous_gradient_steps)
from softac.algos.contract import LearnerBase, encoder_keys
from softac.algos.critics import critics_of
from softac.buffers.sequence import SequenceView
from softac.config import ConfigError, SACConfig
from softac.losses.crossq import joint_q
from softac.losses.sac import actor_loss, alpha_loss, masked_mean, polyak_, state_prediction_loss
from softac.nets import QEnsemble, SquashedGaussianActor, make_encoder
from softac.nets import recurrent
from softac.schedules import LearnerSchedules
from softac.nets.cnn import frames_to_float, random_shift, set_compute_dtype
from softac.nets.encoders import (is_image_leaf, make_observation_encoder, make_state_decoder, resolve_keys,
                                  shared_leaves, shared_without_gradients)


def _is_frame_stack(v: torch.Tensor) -> bool:
    """A sampled uint8 frame-stack leaf ``[B, S, H, W]``, as the frame replay gathers it."""
    return v.dtype == torch.uint8 and v.dim() == 4


def _window_leaves(batch, conv):
    """A window batch (recurrent SAC) with ``conv`` applied once to each leaf ``[W, T + 1, ...]`` of the inputs its
    s and s' views share (s'_t and s_{t+1} are one position, so they are shifted and converted alike)."""
    inputs = batch.obs.inputs
    inputs = dataclasses.replace(inputs, obs={k: conv(v) for k, v in inputs.obs.items()})
    return dataclasses.replace(batch, obs=SequenceView(inputs, "obs"), next_obs=SequenceView(inputs, "next_obs"))


def _shifted(batch, pad: int):
    """``batch`` with every uint8 frame-stack leaf of s and of s' randomly shifted (``algo.image_shift``); in a window
    batch one offset per window, so every stack of its history moves alike and the memory sees no motion the env
    did not make."""
    if isinstance(batch.obs, SequenceView):
        def window(v):  # [W, T + 1, S, H, W]: the window's T + 1 stacks shifted as one stack of (T + 1) S frames
            if v.dtype != torch.uint8 or v.dim() != 5:
                return v
            return random_shift(v.reshape(v.shape[0], -1, *v.shape[3:]), pad).reshape(v.shape)
        return _window_leaves(batch, window)
    leaves = lambda obs: {k: random_shift(v, pad) if _is_frame_stack(v) else v for k, v in obs.items()}
    return dataclasses.replace(batch, obs=leaves(batch.obs), next_obs=leaves(batch.next_obs))


def _frames_as_float(batch, frame_dtype: torch.dtype = torch.float32):
    """``batch`` with its uint8 frame-stack leaves as the CNN's input in its compute dtype (see ``frames_to_float``)
    and its float16 leaves (stored ViT tokens) as float32: each converted once per update, not in each of the
    encoders' 4-5 passes over the batch."""
    def conv(v):
        if _is_frame_stack(v):
            return frames_to_float(v, frame_dtype)
        return v.float() if v.dtype == torch.float16 else v

    if not any(v.dtype in (torch.uint8, torch.float16) for v in batch.obs.values()):
        return batch
    if isinstance(batch.obs, SequenceView):
        return _window_leaves(batch, lambda v: conv(v.flatten(0, 1)).unflatten(0, v.shape[:2]))
    leaves = lambda obs: {k: conv(v) for k, v in obs.items()}
    return dataclasses.replace(batch, obs=leaves(batch.obs), next_obs=leaves(batch.next_obs))


class SACLearner(LearnerBase):
    """SAC with N critics, Polyak targets, and a fixed (v1) or learned (v2) temperature."""

    def __init__(self, cfg: SACConfig, obs_space: gym.spaces.Dict, action_dim: int, device="cpu"):
        self.cfg, self.device = cfg, torch.device(device)
        self.critic_kind = critics_of(cfg)  # expected Q-values or TQC's quantiles: softac.algos.critics
        if cfg.image_shift and not any(is_image_leaf(obs_space[k]) for k in resolve_keys(obs_space, cfg.critic_keys)):
            raise ConfigError(f"algo.image_shift={cfg.image_shift} shifts image frame stacks, and the critics read none "
                             f"(their leaves: {', '.join(resolve_keys(obs_space, cfg.critic_keys))}); set it to 0")
        check_frames_centred(cfg, obs_space)
        # Image leaves: with share_encoder the critic's encoder is the actor's too (detached unless actor_encoder_grad).
        critic_encoder = make_encoder(obs_space, cfg.critic_keys, cfg)
        actor_encoder = make_encoder(obs_space, cfg.actor_keys, cfg, critic_encoder if cfg.share_encoder else None,
                                     detach_shared=not cfg.actor_encoder_grad)
        actor_type = SquashedGaussianActor
        for option in ("state_prediction", "observation_critic"):
            if getattr(cfg, option) and cfg.memory != "none":
                raise ConfigError(f"algo.{option} > 0 works on feed-forward nets; with algo.memory={cfg.memory} "
                                  f"set algo.{option}=0")
        # The auxiliary target that makes the shared image features carry the privileged state (state_prediction).
        self.state_decoder = None
        if cfg.state_prediction:
            self.state_decoder = make_state_decoder(obs_space, actor_encoder, critic_encoder, cfg.actor_keys,
                                                    cfg.critic_keys).to(self.device)
        # The auxiliary critics of the actor's leaves alone, on the shared image encoder (observation_critic).
        observation_encoder = None
        if cfg.observation_critic:
            observation_encoder = make_observation_encoder(obs_space, actor_encoder, critic_encoder, cfg.actor_keys,
                                                           cfg.critic_keys, cfg)
        # The image leaves the update encodes once for every net that reads them with gradients (both options above).
        self._shared_image_keys = (shared_leaves(actor_encoder, critic_encoder)
                                   if self.state_decoder is not None or observation_encoder is not None else ())
        if cfg.memory != "none":  # recurrent SAC: an LSTM or GRU between each encoder and its head
            actor_encoder, critic_encoder, actor_type = recurrent.recurrent_nets(cfg, obs_space, action_dim,
                                                                                 actor_encoder, critic_encoder)
        self.actor = actor_type(actor_encoder, action_dim, cfg.hidden_sizes,
                                cfg.activation, cfg.log_std_min, cfg.log_std_max).to(self.device)
        self.critic = QEnsemble(critic_encoder, action_dim, cfg.hidden_sizes, cfg.n_critics, cfg.activation,
                                cfg.n_quantiles if cfg.critic == "quantile" else None, cfg.critic_layer_norm,
                                (cfg.batch_renorm_momentum, cfg.batch_renorm_warmup) if cfg.crossq else None
                                ).to(self.device)
        if cfg.crossq:
            self.critic.eval()  # the running statistics, except in the critics' own joint pass (see update)
        self.observation_critic = None if observation_encoder is None else QEnsemble(
            observation_encoder, action_dim, cfg.hidden_sizes, cfg.n_critics, cfg.activation,
            cfg.n_quantiles if cfg.critic == "quantile" else None, cfg.critic_layer_norm).to(self.device)
        dtype = fast.fused_dtype(cfg, self.device)
        # Pixels: bf16 precision runs the CNNs' convolutions in bf16 too (fp32 masters; see NatureCNN), and the
        # update converts each frame batch once, straight to that dtype.
        cnn_dtype = torch.bfloat16 if dtype == torch.bfloat16 else None
        self._frame_dtype = cnn_dtype or torch.float32
        critics = torch.nn.ModuleList([self.critic, *self._auxiliary_critics()])
        for net in (self.actor, *critics):
            net.use_fused(dtype)
            set_compute_dtype(net, cnn_dtype)
        # One copy of the critics together: the observation critic's target reads the critics' target encoder.
        # CrossQ has none: y reads the online critics.
        targets = torch.nn.ModuleList() if cfg.crossq else copy.deepcopy(critics).requires_grad_(False)
        self.critic_target = targets[0] if len(targets) else None
        self.observation_critic_target = targets[1] if self.observation_critic is not None else None
        self.log_alpha = torch.tensor(math.log(max(cfg.alpha, 1e-12)), device=self.device,
                                      requires_grad=cfg.learn_alpha)
        self.target_entropy = float(-action_dim if cfg.target_entropy is None else cfg.target_entropy)
        critic_params = {id(p) for p in self.critic.parameters()}
        # A detached shared encoder belongs to the critic's optimizer alone.
        self.actor_opt = adam([p for p in self.actor.parameters()
                               if cfg.actor_encoder_grad or id(p) not in critic_params], cfg.lr_actor, cfg.adam_beta1)
        self.critic_opt = adam([*self.critic.parameters(), *self._auxiliary_parameters()], cfg.lr_critic,
                               cfg.adam_beta1)
        self.alpha_opt = adam([self.log_alpha], cfg.lr_alpha, cfg.adam_beta1) if cfg.learn_alpha else None
        # policy_delay: critic steps taken, and the actor's figures of its last step (logged between its steps).
        self.critic_steps = 0
        self._actor_metrics: dict[str, torch.Tensor] = {}
        # What moves over the run (softac.schedules, set by the loop): the three learning rates, the target entropy.
        self.schedules = LearnerSchedules(
            cfg.lr_schedule, cfg.lr_floor, {"lr_actor": (self.actor_opt, cfg.lr_actor),
                                            "lr_critic": (self.critic_opt, cfg.lr_critic),
                                            "lr_alpha": (self.alpha_opt, cfg.lr_alpha)},
            cfg.exploration_schedule, ("target_entropy", self.target_entropy, cfg.exploration_end,
                                       lambda value: setattr(self, "target_entropy", value)))
        self._online = list(critics.parameters())
        self._target = list(targets.parameters())
        self._initial = self._initial_weights() if cfg.reset_every else {}
        # The leaves the actor reads from the critics' encoder without gradients (a shared CNN): after the critics'
        # step pi(.|s) and Q(s, a~) read one pass of it over s.
        self._reused_leaves = shared_without_gradients(self.actor.encoder, self.critic.encoder)
        # Recurrent SAC: the training envs' memory, and the windows the replay samples.
        self.memory = (recurrent.CollectionMemory(self.actor, self.critic.encoder, cfg.memory_start == "stored")
                       if cfg.memory != "none" else None)
        self.replay_sequences = None
        if self.memory is not None:
            from softac.buffers.sequence import SequenceSettings

            self.replay_sequences = SequenceSettings(cfg.sequence_length, cfg.burn_in, self.memory.state_sizes or None,
                                                     self.memory.stored_state if self.memory.stored else None)
            self.observe = self.memory.observe  # the loop hands each env step to observe(): resets at episode ends
        # State-vector tasks on the fused path take the pure step (softac.algos.sac_step), eager or compiled.
        self._step = fast_update(self)
        self.pure_step = self._step is not None  # whether update() goes through it

    def _auxiliary_critics(self) -> list[QEnsemble]:
        return [self.observation_critic] if self.observation_critic is not None else []

    def _auxiliary_parameters(self) -> list[torch.nn.Parameter]:
        """What the critics' optimiser steps besides the critics: the state decoder, the observation critic's heads
        (its image encoder is the critics')."""
        critic_params = {id(p) for p in self.critic.parameters()}
        nets = [*([self.state_decoder] if self.state_decoder is not None else []), *self._auxiliary_critics()]
        return [p for net in nets for p in net.parameters() if id(p) not in critic_params]

    @property
    def reset_every(self) -> int:
        return self.cfg.reset_every

    def read_keys(self) -> tuple[str, ...] | None:
        return encoder_keys(self.actor, self.critic)

    def compile_update(self, total_updates: int | None = None) -> bool:
        """Compile the pure step as ``algo.compile`` says (auto: when the run makes enough updates to pay back the
        one-off compile, ``softac.fast.compile_update``); returns whether it is compiled."""
        return fast.compile_update(self._step, self.cfg.compile, total_updates)

    @torch.inference_mode()
    def act(self, obs: dict[str, torch.Tensor], deterministic: bool = False) -> torch.Tensor:
        if self.memory is not None:
            return self.memory.act(obs, deterministic)
        return self.actor.act(obs, deterministic)

    def update(self, batch) -> dict[str, torch.Tensor]:
        """One gradient step on critics, actor and alpha, then the Polyak step. No host syncs.

        ``algo.actor_update``: after_critic (the default) steps the critics first and J_pi reads the stepped
        critics; simultaneous takes every loss at the same parameters, then every step, as in the original
        SAC code (one graph per iteration), which lets the critic's Q(s, a) and the actor's Q(s, a~) be one
        pass of the critic ensemble on the fused path. On state-vector tasks the pure step
        (``softac.algos.sac_step``: the same losses, eager or compiled whole) also makes pi(.|s) and pi(.|s') one
        actor pass.
        """
        if self.pure_step:
            return self._step(batch)
        if self.cfg.image_shift:
            batch = _shifted(batch, self.cfg.image_shift)
        batch = _frames_as_float(batch, self._frame_dtype)  # once, not in each of the CNN's 4-5 passes
        cfg = self.cfg
        alpha = self.log_alpha.detach().exp()
        # (bf16 lives inside the fused MLP kernels: bf16 weight copies refreshed once per optimizer step,
        # fp32 outputs, so every loss below is computed in fp32.)
        simultaneous = cfg.actor_update == "simultaneous"
        mask = getattr(batch, "mask", None)  # recurrent SAC's windows: padding and burn-in steps carry no loss
        # a~'s noise first, so that every path (the pure step included) draws the same numbers; under
        # after_critic a~ itself is drawn after the critics' step (a shared encoder the actor trains moves in it).
        noise = torch.randn(batch.action.shape, device=batch.action.device)
        self.critic_steps += 1
        actor_due = self.critic_steps % cfg.policy_delay == 0  # policy_delay: the actor and alpha step this time
        if simultaneous and actor_due:
            action, log_prob = self.actor.sample(batch.obs, noise=noise)
        with torch.no_grad():
            next_action, next_log_prob = self.actor.sample(batch.next_obs)
        # Critics: minimise J_Q toward y = r + gamma (1 - d)(agg_i Q_targ,i(s', a') - alpha log pi(a'|s')).
        # TQC (critic: quantile): y is the kN atoms left of the target critics' pooled quantiles, [B, kN].
        # observation_critic: y_o from its own target critics, which read only the actor's leaves of s'.
        observation_critic, keys = self.observation_critic, self._shared_image_keys
        with torch.no_grad():
            next_shared = ({k: self.critic_target.encoder.leaf[k](batch.next_obs[k]) for k in keys}
                           if observation_critic is not None else None)
            if not cfg.crossq:
                next_q = self.critic_target(batch.next_obs, next_action, features=next_shared)
                y = self.soft_target(cfg.reward_scale * batch.reward, batch.discount, next_q, next_log_prob, alpha)
            if observation_critic is not None:
                next_q_o = self.observation_critic_target(batch.next_obs, next_action, features=next_shared)
                y_o = self.soft_target(cfg.reward_scale * batch.reward, batch.discount, next_q_o, next_log_prob, alpha)
        # state_prediction, observation_critic: the shared image features of s, encoded once for Q(s, a) and for
        # the decoder g or Q_o(o, a).
        shared = {k: self.critic.encoder.leaf[k](batch.obs[k]) for k in keys} if keys else None
        if cfg.crossq:
            # CrossQ: Q(s, a) and Q(s', a') in one pass in training mode (batch statistics of the mixture), y from
            # that pass with the gradient stopped; the actor's Q(s, a~) reads the running statistics.
            self.critic.train()
            q, next_q = joint_q(self.critic, batch.obs, batch.action, batch.next_obs, next_action)
            self.critic.eval()
            y = self.soft_target(cfg.reward_scale * batch.reward, batch.discount, next_q, next_log_prob, alpha)
            loss_q = self.critic_loss(q, y, mask)
            if simultaneous and actor_due:
                with frozen(self.critic):
                    q_pi = self.critic(batch.obs, action)
        elif simultaneous and actor_due:
            q, q_pi = self.critic.q_and_policy_q(batch.obs, batch.action, action, features=shared)
            loss_q = self.critic_loss(q, y, mask)
        else:
            q = self.critic(batch.obs, batch.action, features=shared)
            loss_q = self.critic_loss(q, y, mask)
        loss_critics = loss_q
        if self.state_decoder is not None:  # J_Q + lambda J_s: one step of the critics' optimiser over encoder and g
            loss_s = state_prediction_loss(self.state_decoder(shared), self.state_decoder.target(batch.obs))
            loss_critics = loss_q + cfg.state_prediction * loss_s
        if observation_critic is not None:  # J_Q + lambda_o J_Q_o: its loss reaches the shared encoder too
            loss_o = self.critic_loss(observation_critic(batch.obs, batch.action, features=shared), y_o)
            loss_critics = loss_critics + cfg.observation_critic * loss_o
        metrics = {"loss_q": loss_q.detach(), "alpha": alpha,
                   # over the steps that carry loss: a window batch's padding would pull both toward 0
                   "q": masked_mean(q.detach().mean(-1) if q.dim() > 2 else q.detach(), mask).mean()}
        if self.state_decoder is not None:
            metrics["loss_state"] = loss_s.detach()
        if observation_critic is not None:
            metrics["loss_q_observation"] = loss_o.detach()
        if not actor_due:  # policy_delay: the critics alone this time
            simultaneous_gradient_steps([(self.critic_opt, loss_critics)])
            if self._target:
                polyak_(self._target, self._online, cfg.tau)
            return {**metrics, **self._actor_metrics}
        if not simultaneous:  # the critics' step first; J_pi then reads the stepped critics
            gradient_step(self.critic_opt, loss_critics)
            # pi(.|s) and Q(s, a~) read the same features of s from a shared encoder the actor reads detached:
            # one encoder pass (a CNN's on pixels) instead of two.
            features = (self.critic.encoder.leaf_features(batch.obs, self._reused_leaves) if self._reused_leaves
                        else None)
            action, log_prob = self.actor.sample(batch.obs, noise=noise, features=features)
            with frozen(self.critic):
                q_pi = self.critic(batch.obs, action, features=features)
        # Actor: minimise J_pi = E[alpha log pi(a~|s) - agg_i Q_i(s, a~)], gradients through a~ only.
        loss_pi = actor_loss(log_prob, self.policy_value(q_pi), alpha, mask)
        actor_metrics = {"loss_pi": loss_pi.detach(), "entropy": masked_mean(-log_prob.detach(), mask)}
        steps = [(self.critic_opt, loss_critics)] if simultaneous else []
        steps.append((self.actor_opt, loss_pi))
        if self.alpha_opt is not None:
            # Temperature: minimise J(alpha) = E[-alpha (log pi + H_bar)]. J_pi reads alpha detached and
            # J(alpha) reads log pi detached, so each loss reaches only its own parameters.
            loss_alpha = alpha_loss(self.log_alpha, log_prob, self.target_entropy, mask)
            steps.append((self.alpha_opt, loss_alpha))
            actor_metrics["loss_alpha"] = loss_alpha.detach()
        simultaneous_gradient_steps(steps)
        if self._target:
            polyak_(self._target, self._online, cfg.tau)
        self._actor_metrics = actor_metrics
        return {**metrics, **actor_metrics}

    # -- the critic's kind: expected Q-values, or TQC's quantiles (softac.algos.critics)
    def soft_target(self, reward, discount, next_q, next_log_prob, alpha) -> torch.Tensor:
        """y from the target critics at (s', a'): ``next_q: [N, B]`` aggregated (``algo.aggregation``) -> ``[B]``; TQC's
        quantiles ``[N, B, M]`` pooled and truncated -> ``[B, kN]`` atoms."""
        return self.critic_kind.target(reward, discount, next_q, next_log_prob, alpha)

    def critic_loss(self, q: torch.Tensor, y: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """J_Q (squared TD error), or TQC's quantile Huber loss of every quantile against every atom of y
        (``mask``: the steps of a window batch that carry loss)."""
        return self.critic_kind.loss(q, y, mask)

    def policy_value(self, q_pi: torch.Tensor) -> torch.Tensor:
        """The Q(s, a~) the actor maximises: the critics aggregated, or TQC's mean over all quantiles ``[B]``."""
        return self.critic_kind.policy_value(q_pi)

    # -- periodic resets (algo.reset_every)
    def _initial_weights(self) -> dict[str, tuple[list[torch.Tensor], list[torch.Tensor]]]:
        """Per net of ``algo.reset``: its parameters and a copy of their values now, as built. A shared encoder is
        the critics' (the actor reads it through a detached view): resetting the actor alone leaves it."""
        critic_params = {id(p) for p in self.critic.parameters()}
        out = {}
        for name in dict.fromkeys(self.cfg.reset):
            # (the critics' buffers too: CrossQ's running statistics go back to their initial values with them)
            params = [*self.critic.parameters(), *self.critic.buffers(), *self._auxiliary_parameters()] \
                if name == "critic" else [p for p in self.actor.parameters() if id(p) not in critic_params]
            out[name] = (params, [p.detach().clone() for p in params])
        return out

    @torch.no_grad()
    def reset_networks(self) -> None:
        """Nikishin et al. 2022's reset: the nets of ``algo.reset`` back to their initial weights, with a fresh Adam
        (their moments and step counts cleared, as a new optimiser has them); reset critics are copied into the
        targets. alpha, its optimiser and the replay stay."""
        for params, initial in self._initial.values():
            torch._foreach_copy_(params, initial)
            for opt in (self.actor_opt, self.critic_opt):
                for p in params:
                    opt.state.pop(p, None)
            torch.autograd.graph.increment_version(params)  # the fused kernels' weight copies refresh
        if "critic" in self._initial and self._target:
            torch._foreach_copy_(self._target, self._online)
            torch.autograd.graph.increment_version(self._target)

    # -- checkpoints: state dicts of tensors only (loaded with weights_only=True)
    def state_dict(self) -> dict:
        state = {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                 "log_alpha": self.log_alpha.detach().clone(),
                 "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict()}
        if self.critic_target is not None:
            state["critic_target"] = self.critic_target.state_dict()
        if self.cfg.policy_delay > 1:  # where the actor's next step falls, and what the rows log until then
            state["critic_steps"] = self.critic_steps
            state["actor_metrics"] = {k: v.detach().clone() for k, v in self._actor_metrics.items()}
        if self.alpha_opt is not None:
            state["alpha_opt"] = self.alpha_opt.state_dict()
        if self.state_decoder is not None:
            state["state_decoder"] = self.state_decoder.state_dict()
        if self.observation_critic is not None:
            state["observation_critic"] = self.observation_critic.state_dict()
            state["observation_critic_target"] = self.observation_critic_target.state_dict()
        if self.memory is not None:
            state["memory"] = self.memory.state_dict()  # each training env's recurrent state: --resume is exact
        return state

    def load_state_dict(self, state: dict) -> None:
        if self.state_decoder is not None and "state_decoder" not in state:  # checked before anything is loaded
            raise ConfigError("the checkpoint has no state decoder: it was trained with algo.state_prediction=0; "
                              "resume it with that setting")
        if self.observation_critic is not None and "observation_critic" not in state:
            raise ConfigError("the checkpoint has no observation critic: it was trained with "
                              "algo.observation_critic=0; resume it with that setting")
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        if self.critic_target is not None:
            self.critic_target.load_state_dict(state["critic_target"])
        self.critic_steps = int(state.get("critic_steps", 0))
        self._actor_metrics = dict(state.get("actor_metrics", {}))
        if self.state_decoder is not None:
            self.state_decoder.load_state_dict(state["state_decoder"])
        if self.observation_critic is not None:
            self.observation_critic.load_state_dict(state["observation_critic"])
            self.observation_critic_target.load_state_dict(state["observation_critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        if self.alpha_opt is not None:
            self.alpha_opt.load_state_dict(state["alpha_opt"])
        if self.memory is not None:
            self.memory.load_state_dict(state.get("memory"))
