"""Recurrent encoders: an LSTM or GRU between any encoder and the SAC heads (Ni, Eysenbach & Salakhutdinov 2022).

At step k the recurrent layer reads ``x_k = [enc(o_k), a_{k-1}, r_{k-1}]`` (each part switchable,
``algo.memory_inputs``) and the head reads ``[h_k, enc(o_k)]``; the actor's head is the squashed Gaussian and the
critics' the Q ensemble over ``[h_k, enc(o_k), a_k]``, both unchanged, so the SAC update is the same code for both.
What the encoder is given says how it runs:

* a :class:`SequenceView` (the update; :class:`~softac.buffers.sequence.SequenceReplay` samples it): the whole
  window batch, ``[W * L, F]`` features of its steps after the burn-in (the burn-in runs without gradients, R2D2);
* a :class:`MemoryStep` (collection, evaluation, deployment): one step of ``N`` envs from an explicit memory, whose
  next state the encoder writes into the step.

A memory is ``{"state": {layer name: [N, S]}, "prev_action": [N, A], "prev_reward": [N]}`` of plain tensors
(a checkpoint holds it as it is); an LSTM's flat state is ``[h, c]`` (S = 2H), a GRU's ``h``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from softac.nets.heads import SquashedGaussianActor


@dataclass
class MemoryStep:
    """The observation leaves of one step of ``N`` envs with the memory they are read with."""

    obs: dict[str, torch.Tensor]
    memory: dict
    next_state: dict[str, torch.Tensor] = field(default_factory=dict)


@dataclass
class SequenceInputs:
    """One sampled window batch as the recurrent layers read it (``W`` windows, ``T`` steps)."""

    obs: dict[str, torch.Tensor]  # [W, T + 1, ...]: o_0, then s'_0 .. s'_{T-1}
    prev_action: torch.Tensor     # [W, T + 1, A]: a_{k-1} (zero at an episode's first step)
    prev_reward: torch.Tensor     # [W, T + 1]
    burn_in: int
    start_state: dict[str, torch.Tensor] | None = None  # name -> [W, state width]; None: zero start


@dataclass
class SequenceView:
    """The observations of a window batch's steps (``part="obs"``: s_t) or of their next steps (``"next_obs"``:
    s'_t), for the steps after the burn-in: what a recurrent encoder turns into ``[W * L, F]`` features."""

    inputs: SequenceInputs
    part: str

    def values(self):
        return self.inputs.obs.values()


def new_memory(state_sizes: dict[str, int], n: int, action_dim: int, device="cpu") -> dict:
    """The memory of ``n`` envs at their episodes' start: zero state, no previous action or reward."""
    return {"state": {name: torch.zeros(n, s, device=device) for name, s in state_sizes.items()},
            "prev_action": torch.zeros(n, action_dim, device=device), "prev_reward": torch.zeros(n, device=device)}


def reset_rows(memory: dict, done) -> None:
    """Zero the memory of the envs ``done`` (a bool vector) in place: their next step starts an episode."""
    done = torch.as_tensor(done, dtype=torch.bool, device=memory["prev_reward"].device)
    if not bool(done.any()):
        return
    for s in memory["state"].values():
        s[done] = 0
    memory["prev_action"][done] = 0
    memory["prev_reward"][done] = 0


class RecurrentEncoder(nn.Module):
    """``base`` encoder, then an LSTM or GRU over ``[enc(o_k), a_{k-1}, r_{k-1}]``; outputs ``[h_k, enc(o_k)]``."""

    def __init__(self, base: nn.Module, action_dim: int, kind: str, hidden: int, inputs: tuple[str, ...], name: str):
        super().__init__()
        self.base, self.kind, self.hidden, self.inputs, self.name = base, kind, hidden, tuple(inputs), name
        self.keys = tuple(base.keys)
        self.action_dim = action_dim
        in_dim = (base.out_dim if "obs" in inputs else 0) + (action_dim if "action" in inputs else 0) + \
            (1 if "reward" in inputs else 0)
        self.rnn = (nn.LSTM if kind == "lstm" else nn.GRU)(in_dim, hidden, batch_first=True)
        self.state_size = 2 * hidden if kind == "lstm" else hidden
        self.out_dim = hidden + base.out_dim

    # -- the flat state [N, S] and the RNN's own form
    def _unflat(self, flat: torch.Tensor):
        h = flat[:, :self.hidden].unsqueeze(0).contiguous()
        return (h, flat[:, self.hidden:].unsqueeze(0).contiguous()) if self.kind == "lstm" else h

    def _flat(self, state) -> torch.Tensor:
        return torch.cat([state[0][0], state[1][0]], -1) if self.kind == "lstm" else state[0]

    def _rnn_input(self, enc: torch.Tensor, prev_action: torch.Tensor, prev_reward: torch.Tensor) -> torch.Tensor:
        parts = [enc] if "obs" in self.inputs else []
        if "action" in self.inputs:
            parts.append(prev_action)
        if "reward" in self.inputs:
            parts.append(prev_reward.unsqueeze(-1))
        return torch.cat(parts, -1) if len(parts) > 1 else parts[0]

    def sequence(self, inputs) -> torch.Tensor:
        """``[W, L + 1, F]``: the features at the window positions after the burn-in (see SequenceInputs)."""
        w, t1 = inputs.prev_reward.shape
        enc = self.base({k: inputs.obs[k].reshape(w * t1, *inputs.obs[k].shape[2:]) for k in self.keys})
        enc = enc.reshape(w, t1, -1)
        x = self._rnn_input(enc, inputs.prev_action, inputs.prev_reward)
        start = (inputs.start_state or {}).get(self.name)
        state = self._unflat(start if start is not None else x.new_zeros(w, self.state_size))
        b = inputs.burn_in
        if b:
            with torch.no_grad():  # the burn-in only builds the state (R2D2)
                _, state = self.rnn(x[:, :b], state)
            state = tuple(s.detach() for s in state) if isinstance(state, tuple) else state.detach()
        h, _ = self.rnn(x[:, b:], state)
        return torch.cat([h, enc[:, b:]], -1)

    def cell(self, x: torch.Tensor, flat: torch.Tensor) -> torch.Tensor:
        """One step of the layer's own equations with its weights, ``x: [N, in]``, flat state ``[N, S]`` -> next
        flat state: what ``self.rnn`` computes for a sequence of one, at a few matmuls' cost instead of the fused
        sequence kernel's fixed ~1 ms (and as plain ONNX ops).

        LSTM: i, f, g, o = x W_ih' + b_ih + h W_hh' + b_hh;  c' = s(f) c + s(i) tanh(g);  h' = s(o) tanh(c').
        GRU:  r = s(.), z = s(.) of the same sums;  n = tanh(x W_in' + b_in + r (h W_hn' + b_hn));  h' = (1 - z) n + z h.
        """
        r = self.rnn
        gi = x @ r.weight_ih_l0.t() + r.bias_ih_l0
        h = flat[:, :self.hidden]
        gh = h @ r.weight_hh_l0.t() + r.bias_hh_l0
        if self.kind == "lstm":
            i, f, g, o = (gi + gh).chunk(4, -1)
            c = torch.sigmoid(f) * flat[:, self.hidden:] + torch.sigmoid(i) * torch.tanh(g)
            return torch.cat([torch.sigmoid(o) * torch.tanh(c), c], -1)
        (ir, iz, i_n), (hr, hz, hn) = gi.chunk(3, -1), gh.chunk(3, -1)
        reset, update = torch.sigmoid(ir + hr), torch.sigmoid(iz + hz)
        n = torch.tanh(i_n + reset * hn)
        return (1 - update) * n + update * h

    def step(self, step: MemoryStep) -> torch.Tensor:
        """``[N, F]`` for one step; writes the layer's next state into ``step.next_state``."""
        m = step.memory
        enc = self.base({k: step.obs[k] for k in self.keys})
        x = self._rnn_input(enc, m["prev_action"].to(enc.dtype), m["prev_reward"].to(enc.dtype))
        state = self.cell(x, m["state"][self.name].to(enc.dtype))
        step.next_state[self.name] = state
        return torch.cat([state[:, :self.hidden], enc], -1)

    def forward(self, obs, features=None) -> torch.Tensor:
        if isinstance(obs, SequenceView):
            out = self.sequence(obs.inputs)
            out = out[:, :-1] if obs.part == "obs" else out[:, 1:]
            return out.reshape(-1, out.shape[-1])
        if isinstance(obs, MemoryStep):
            return self.step(obs)
        raise TypeError("a recurrent encoder reads a MemoryStep (one step with its memory) or a SequenceView; "
                        "call the actor's act(), which carries the memory")


class DetachedMemory(nn.Module):
    """Another network's recurrent encoder, read without gradients (``algo.memory_shared``)."""

    def __init__(self, module: RecurrentEncoder):
        super().__init__()
        self.module = module
        self.keys, self.name, self.out_dim = module.keys, module.name, module.out_dim
        self.state_size = module.state_size

    def forward(self, obs, features=None) -> torch.Tensor:
        with torch.no_grad():
            return self.module(obs)


class RecurrentGaussianActor(SquashedGaussianActor):
    """The squashed Gaussian actor over a recurrent encoder. ``act(obs)`` with plain leaves carries its own
    memory, as a deployed actor does: call ``reset_memory()`` at each episode's start and ``observe_reward(r)``
    after each step (where the memory reads rewards); ``act(MemoryStep)`` uses the memory given instead."""

    recurrent = True

    def __init__(self, *args, state_sizes: dict[str, int], **kwargs):
        super().__init__(*args, **kwargs)
        self.state_sizes = dict(state_sizes)
        self.action_dim = self.head.out_features // 2
        self.carried: dict | None = None

    def new_memory(self, n: int, device=None) -> dict:
        device = device if device is not None else self.head.weight.device
        return new_memory(self.state_sizes, n, self.action_dim, device)

    def reset_memory(self) -> None:
        self.carried = None

    def observe_reward(self, reward) -> None:
        if self.carried is not None:
            self.carried["prev_reward"] = torch.as_tensor(reward, dtype=torch.float32,
                                                          device=self.carried["prev_reward"].device).reshape(-1)

    def act(self, obs, deterministic: bool = False) -> torch.Tensor:
        if isinstance(obs, MemoryStep):
            return super().act(obs, deterministic)
        n = next(iter(obs.values())).shape[0]
        if self.carried is None or self.carried["prev_reward"].shape[0] != n:
            self.carried = self.new_memory(n)
        step = MemoryStep(obs, self.carried)
        action = super().act(step, deterministic)
        # Detached: a caller outside no_grad must not grow one graph over the whole episode.
        self.carried = {"state": {**self.carried["state"], **{k: v.detach() for k, v in step.next_state.items()}},
                        "prev_action": action.detach().float(), "prev_reward": self.carried["prev_reward"]}
        return action

    def act_step(self, obs: dict, state: dict, prev_action: torch.Tensor, prev_reward: torch.Tensor,
                 deterministic: bool = True):
        """A pure step (export): ``(action, next state)`` from explicit state, previous action and reward."""
        step = MemoryStep(obs, {"state": state, "prev_action": prev_action, "prev_reward": prev_reward})
        action = super().act(step, deterministic)
        return action, step.next_state


def memory_encoders(base_actor: nn.Module, base_critic: nn.Module, cfg, action_dim: int):
    """The actor's and the critics' recurrent encoders over their base encoders, as ``algo.memory*`` say: separate
    layers, or one (the critics') that the actor reads detached (``memory_shared``)."""
    make = lambda base, name: RecurrentEncoder(base, action_dim, cfg.memory, cfg.memory_hidden, cfg.memory_inputs,
                                               name)
    critic = make(base_critic, "critic")
    actor = DetachedMemory(critic) if cfg.memory_shared else make(base_actor, "actor")
    return actor, critic


def check_memory_settings(cfg, obs_space) -> None:
    """Refuse, in one line, the settings recurrent SAC cannot honour (before any net is built)."""
    from softac.schema import ConfigError
    from softac.nets.encoders import is_image_leaf, is_token_leaf, resolve_keys

    actor_keys, critic_keys = resolve_keys(obs_space, cfg.actor_keys), resolve_keys(obs_space, cfg.critic_keys)
    encoded = [k for k in dict.fromkeys(actor_keys + critic_keys)
               if is_image_leaf(obs_space[k]) or is_token_leaf(obs_space[k])]
    if cfg.memory_shared and cfg.actor_encoder_grad:
        raise ConfigError("algo.actor_encoder_grad=true with algo.memory_shared=true: the actor reads the critics' "
                          "memory, encoder included, without gradients, so its loss trains neither; set one to false")
    if cfg.memory_shared and encoded and not cfg.share_encoder:
        raise ConfigError(f"algo.share_encoder=false with algo.memory_shared=true: the actor reads the critics' memory "
                          f"over the critics' encoder of {', '.join(encoded)}, so it cannot have its own; set "
                          f"algo.share_encoder=true or algo.memory_shared=false")
    if cfg.memory_shared and set(actor_keys) != set(critic_keys):
        raise ConfigError(f"algo.memory_shared=true: one memory for actor and critics needs them to read the same "
                          f"leaves (actor: {', '.join(actor_keys)}; critics: {', '.join(critic_keys)}), or the actor "
                          f"would read the critics' privileged ones; set algo.memory_shared=false")
    if cfg.compile == "on":
        raise ConfigError(f"algo.compile=on compiles the hand-written update, and recurrent nets "
                          f"(algo.memory={cfg.memory}) take the autograd one; use algo.compile=auto or off")


def recurrent_nets(cfg, obs_space, action_dim: int, actor_encoder: nn.Module, critic_encoder: nn.Module):
    """``(actor encoder, critic encoder, actor class)`` of recurrent SAC over the plain encoders."""
    from functools import partial

    check_memory_settings(cfg, obs_space)
    actor_encoder, critic_encoder = memory_encoders(actor_encoder, critic_encoder, cfg, action_dim)
    sizes = {e.name: e.state_size for e in (actor_encoder, critic_encoder)}
    return actor_encoder, critic_encoder, partial(RecurrentGaussianActor, state_sizes=sizes)


class CollectionMemory:
    """The training envs' memory, carried by the learner from one env step to the next and reset at each env's
    episode end (the loop hands every step to ``observe``): what the collecting actor reads, and with
    ``memory_start: stored`` what the replay keeps for each transition.

    Only the actor's layer runs for the action; with stored states the critics' own layer steps too, so that a
    window can start from the state both had."""

    def __init__(self, actor: RecurrentGaussianActor, critic_encoder: nn.Module, stored: bool):
        self.actor, self.stored = actor, stored
        self.layers = [actor.encoder] + ([critic_encoder] if stored and critic_encoder.name != actor.encoder.name
                                         else [])
        self.state_sizes = {e.name: e.state_size for e in self.layers} if stored else {}
        self.memory: dict | None = None
        self._pending: dict | None = None

    def _ensure(self, n: int, device) -> None:
        if self.memory is None or self.memory["prev_reward"].shape[0] != n:
            self.memory = self.actor.new_memory(n, device)

    def _step(self, obs: dict) -> MemoryStep:
        self._ensure(next(iter(obs.values())).shape[0], self.actor.head.weight.device)
        return MemoryStep(obs, self.memory)

    @torch.inference_mode()
    def act(self, obs: dict, deterministic: bool = False) -> torch.Tensor:
        step = self._step(obs)
        action = self.actor.act(step, deterministic)
        for layer in self.layers[1:]:
            layer(step)
        self._pending = step.next_state
        return action

    @torch.inference_mode()
    def observe(self, transition) -> None:
        """After an env step: the memory takes the step's state, action and reward; an env whose episode ended
        starts the next one from zero. A step taken without ``act`` (the warm-up's random actions) is read too."""
        if self._pending is None:
            obs = {k: torch.as_tensor(v, device=self.actor.head.weight.device) for k, v in transition.obs.items()}
            step = self._step(obs)
            for layer in self.layers:
                layer(step)
            self._pending = step.next_state
        device = self.memory["prev_reward"].device
        self.memory = {"state": {**self.memory["state"], **self._pending},
                       "prev_action": torch.as_tensor(transition.action, dtype=torch.float32, device=device).clone(),
                       "prev_reward": torch.as_tensor(transition.reward, dtype=torch.float32, device=device).clone()}
        self._pending = None
        reset_rows(self.memory, transition.done)

    @torch.inference_mode()
    def stored_state(self, n: int) -> torch.Tensor:
        """The collecting layers' states before the step being stored, ``[n, sum(state_sizes)]`` (``n`` envs)."""
        self._ensure(n, self.actor.head.weight.device)
        return torch.cat([self.memory["state"][name] for name in self.state_sizes], 1)

    def state_dict(self) -> dict | None:
        if self.memory is None:
            return None
        return {"state": {k: v.clone() for k, v in self.memory["state"].items()},
                "prev_action": self.memory["prev_action"].clone(), "prev_reward": self.memory["prev_reward"].clone()}

    def load_state_dict(self, state: dict | None) -> None:
        self.memory = None if state is None else {
            "state": {k: v.clone() for k, v in state["state"].items()},
            "prev_action": state["prev_action"].clone(), "prev_reward": state["prev_reward"].clone()}
        self._pending = None
