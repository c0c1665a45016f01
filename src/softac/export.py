"""Deployment: the actor alone with its encoder, as ONNX, checked against PyTorch with onnxruntime.

What is exported is what drives the car: the actor's own observation leaves in, the
deterministic action out (SAC's ``tanh(mu)``, TD3's and DDPG's ``mu(s)``, PPO's normalised mean,
SARSA's greedy control; and the same action in the env's units). No critic and no
privileged leaf is in the graph. An actor that reads frozen ViT features gets the backbone inside
the graph, so the exported actor still takes camera frames (``image``), not features.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

import numpy as np
import torch
from torch import nn

from softac.config import ConfigError
from softac.nets.cnn import set_compute_dtype
from softac.policy import NonFinitePolicy, actor_encoder


class DeployedActor(nn.Module):
    """The actor's leaves -> ``(action in env units, action in [-1, 1])``; ViT features computed inside."""

    def __init__(self, actor: nn.Module, keys: tuple[str, ...], low: np.ndarray, high: np.ndarray, vit=None,
                 vit_image_key: str = "image"):
        super().__init__()
        self.actor, self.keys, self.vit, self.vit_image_key = actor, keys, vit, vit_image_key
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32))

    @property
    def input_keys(self) -> tuple[str, ...]:
        """The graph's inputs: the actor's leaves, with ``features`` replaced by the frames it is computed from."""
        keys = [self.vit_image_key if (k == "features" and self.vit is not None) else k for k in self.keys]
        return tuple(dict.fromkeys(keys))

    def forward(self, *inputs: torch.Tensor):
        obs = dict(zip(self.input_keys, inputs))
        if self.vit is not None and "features" in self.keys:
            frames = obs[self.vit_image_key]  # [B, S, H, W] uint8
            b, s = frames.shape[:2]
            obs["features"] = self.vit(frames.reshape(b * s, *frames.shape[2:])).reshape(b, s, self.vit.n_tokens, -1)
        a = self.actor.act({k: obs[k] for k in self.keys}, deterministic=True)
        return self.low + (a + 1) * (self.high - self.low) / 2, a


def deployed_actor(run: str | Path, best: bool = False):
    """``(DeployedActor, example inputs, cfg)`` from a run directory or checkpoint (``best``: the run's best.pt)."""
    from softac.policy import load_learner, run_spec

    cfg, algo, state = load_learner(run, best=best)
    spec = run_spec(state, cfg)
    actor = copy.deepcopy(algo.actor).eval()
    for m in actor.modules():
        if hasattr(m, "use_fused"):
            m.use_fused(None)  # the plain modules (same weights) trace to standard ONNX ops
    set_compute_dtype(actor, None)  # fp32 convolutions: ONNX Runtime's CPU Conv has no bf16 kernel
    keys = tuple(getattr(actor_encoder(actor), "keys", ()))
    if not keys:
        raise ConfigError(f"{run}: the actor's encoder does not say which leaves it reads")
    vit = None
    if "features" in keys:
        from softac.envs.tasks import frozen_features

        vit = frozen_features(cfg.env)
        if vit is None:
            raise ConfigError(f"{run}: the actor reads 'features' but its env ({cfg.env.id}) computes no frozen "
                              f"features for it")
    deployed = RecurrentDeployedActor if getattr(actor, "recurrent", False) else DeployedActor
    model = deployed(actor, keys, spec.action_low, spec.action_high, vit).eval()
    # An example observation drawn from the spec's leaves (no env is opened to export a policy).
    space = spec.observation_space
    space.seed(0)
    memory = getattr(model, "memory_keys", ())  # a recurrent actor's "state" input is no observation leaf "state"
    example = tuple(torch.as_tensor(np.asarray(space[k].sample()))[None] for k in model.input_keys
                    if k in space.spaces and k not in memory)
    if deployed is RecurrentDeployedActor:
        example += model.initial_memory(1)
    return model, example, cfg


def export_onnx(run: str | Path, out: str | Path | None = None, atol: float = 1e-4, best: bool = False) -> dict:
    """Write ``actor.onnx`` beside the run (or to ``out``) and check it with onnxruntime; returns a summary.

    The model is written to a temporary file beside ``out`` and renamed only once onnxruntime agrees with
    PyTorch on finite actions, so a model that fails the check is never left where a user would deploy it."""
    model, example, cfg = deployed_actor(run, best)
    run = Path(run)
    out = Path(out) if out else (run if run.is_dir() else run.parent) / ("actor-best.onnx" if best else "actor.onnx")
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        if isinstance(model, RecurrentDeployedActor):
            worst = _write_checked_recurrent(model, example, tmp, atol)
        else:
            worst = _write_checked(model, example, tmp, atol)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    params = sum(p.numel() for p in model.parameters())
    return {"path": str(out), "inputs": list(model.input_keys), "max_abs_diff": worst, "parameters": params,
            "bytes": out.stat().st_size, "env": cfg.env.id}


def _write_checked(model: DeployedActor, example: tuple, out: Path, atol: float) -> float:
    """Export ``model`` to ``out`` and return the largest difference of onnxruntime's actions from PyTorch's."""
    import onnxruntime as ort

    names = list(model.input_keys)
    with torch.no_grad():
        torch.onnx.export(model, example, str(out), input_names=names, output_names=["action", "action_normalized"],
                          dynamic_axes={n: {0: "batch"} for n in names + ["action", "action_normalized"]},
                          opset_version=17, dynamo=False)
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    # Check on the example and on a batch of random inputs of the same kinds.
    g = torch.Generator().manual_seed(0)
    batch = tuple(torch.randint(0, 256, (3, *x.shape[1:]), generator=g, dtype=x.dtype) if x.dtype == torch.uint8
                  else torch.randn((3, *x.shape[1:]), generator=g).to(x.dtype) for x in example)
    worst = 0.0
    for inputs in (example, batch):
        with torch.no_grad():
            want = model(*inputs)[0].numpy()
        got = session.run(["action"], {n: x.numpy() for n, x in zip(names, inputs)})[0]
        if not (np.isfinite(want).all() and np.isfinite(got).all()):
            # NaN - NaN is NaN, and max() over NaNs reports 0: a broken model would "match" exactly.
            raise NonFinitePolicy("the actor's actions on sample observations hold NaN or inf; no model written")
        worst = max(worst, float(np.abs(got - want).max()))
    if worst > atol:
        raise RuntimeError(f"exported actor differs from PyTorch by {worst:.2e} (> {atol:.0e})")
    return worst


# --------------------------------------------------------------------------- recurrent actors (algo.memory)
class RecurrentDeployedActor(DeployedActor):
    """A recurrent actor with its memory as explicit inputs and outputs: ``(leaves..., [prev_action],
    [prev_reward], state) -> (action in env units, action in [-1, 1], next state)``.

    ``state`` is the recurrent layer's flat state ``[B, S]`` (an LSTM's ``[h, c]``), zero at an episode's first
    step, as are the previous action (feed back ``action_normalized``) and reward; only the inputs the memory reads
    (``algo.memory_inputs``) are in the graph."""

    def __init__(self, actor: nn.Module, keys: tuple[str, ...], low: np.ndarray, high: np.ndarray, vit=None,
                 vit_image_key: str = "image"):
        if vit is not None:
            raise ConfigError("export: a recurrent actor over ViT features is not supported")
        super().__init__(actor, keys, low, high)
        layer = actor.encoder
        self.layer_name, self.state_size = layer.name, layer.state_size
        reads = getattr(layer, "module", layer).inputs
        self.memory_keys = tuple(k for k, read in (("prev_action", "action" in reads),
                                                   ("prev_reward", "reward" in reads)) if read) + ("state",)
        clash = [k for k in self.memory_keys if k in keys]
        if clash:
            raise ConfigError(f"export: the actor reads observation leaves named {', '.join(clash)}, the names of the "
                              f"recurrent actor's memory inputs; rename those leaves or set algo.actor_keys without them")

    @property
    def input_keys(self) -> tuple[str, ...]:
        return self.keys + self.memory_keys

    def initial_memory(self, n: int) -> tuple[torch.Tensor, ...]:
        """The memory inputs at an episode's start for ``n`` envs, in ``memory_keys`` order."""
        shapes = {"prev_action": (n, self.actor.action_dim), "prev_reward": (n,), "state": (n, self.state_size)}
        return tuple(torch.zeros(shapes[k]) for k in self.memory_keys)

    def forward(self, *inputs: torch.Tensor):
        named = dict(zip(self.input_keys, inputs))
        n = named["state"].shape[0]
        prev_action = named.get("prev_action", named["state"].new_zeros(n, self.actor.action_dim))
        prev_reward = named.get("prev_reward", named["state"].new_zeros(n))
        a, state = self.actor.act_step({k: named[k] for k in self.keys}, {self.layer_name: named["state"]},
                                       prev_action, prev_reward, deterministic=True)
        return self.low + (a + 1) * (self.high - self.low) / 2, a, state[self.layer_name]


def _write_checked_recurrent(model: RecurrentDeployedActor, example: tuple, out: Path, atol: float,
                             steps: int = 200) -> float:
    """Export ``model`` to ``out``; return the largest difference of onnxruntime's actions from PyTorch's over an
    episode of ``steps`` random observations (each side feeding back its own state and action), on 3 envs."""
    import onnxruntime as ort

    names = list(model.input_keys)
    outputs = ["action", "action_normalized", "next_state"]
    with torch.no_grad():
        torch.onnx.export(model, example, str(out), input_names=names, output_names=outputs,
                          dynamic_axes={n: {0: "batch"} for n in names + outputs}, opset_version=17, dynamo=False)
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    g = torch.Generator().manual_seed(0)
    n_leaves = len(model.keys)
    leaves = [x for x in example[:n_leaves]]
    ours = theirs = dict(zip(model.memory_keys, model.initial_memory(3)))
    worst = 0.0
    for _ in range(steps):
        obs = [torch.randint(0, 256, (3, *x.shape[1:]), generator=g, dtype=x.dtype) if x.dtype == torch.uint8
               else torch.randn((3, *x.shape[1:]), generator=g).to(x.dtype) for x in leaves]
        reward = torch.randn(3, generator=g)
        with torch.no_grad():
            _, want, want_state = model(*obs, *ours.values())
        got, got_state = session.run(["action_normalized", "next_state"],
                                     {**{n: x.numpy() for n, x in zip(names, obs)},
                                      **{k: v.numpy() for k, v in theirs.items()}})
        if not (np.isfinite(want.numpy()).all() and np.isfinite(got).all()):
            raise NonFinitePolicy("the actor's actions on sample observations hold NaN or inf; no model written")
        worst = max(worst, float(np.abs(got - want.numpy()).max()))
        step = lambda action, state: {"prev_action": action, "prev_reward": reward, "state": state}
        ours = {k: v for k, v in step(want, want_state).items() if k in model.memory_keys}
        theirs = {k: v for k, v in step(torch.as_tensor(got), torch.as_tensor(got_state)).items()
                  if k in model.memory_keys}
    if worst > atol:
        raise RuntimeError(f"exported actor differs from PyTorch by {worst:.2e} (> {atol:.0e}) over {steps} steps")
    return worst
