"""Pieces every learner uses: optimizers, gradient steps, freezing, autocast."""

from __future__ import annotations

import torch
from torch import nn

from softac import fast
from softac.config import ConfigError
from softac.fast.adam import adam_hyper, fused_adam_, is_plain_fused_adam
from softac.learners import LEARNERS, variant
from softac.nets.encoders import frozen, is_image_leaf, resolve_keys  # (frozen re-exported: learners freeze critics)


def adam(params, lr: float, beta1: float = 0.9) -> torch.optim.Adam:
    """Adam with the fused kernel where torch has one (CPU and CUDA): one call instead of a per-tensor loop."""
    params, betas = list(params), (beta1, 0.999)
    try:
        return torch.optim.Adam(params, lr=lr, betas=betas, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, betas=betas, foreach=True)


def _fused_adam_state(opt: torch.optim.Optimizer):
    """The tensors of a fused Adam's one param group when its step can be one direct kernel call, else None."""
    if not is_plain_fused_adam(opt):
        return None
    group = opt.param_groups[0]
    params = [p for p in group["params"] if p.grad is not None]
    states = [opt.state.get(p) for p in params]
    if not params or any(not s for s in states):
        return None  # first step: let torch.optim initialise the state
    return group, params, states


def optimizer_step(opt: torch.optim.Optimizer) -> None:
    """``opt.step()``; a fused Adam goes straight to its kernel (the same ``torch._fused_adam_`` call that
    ``Adam.step`` makes, so the result is identical), skipping ~0.1 ms of Python bookkeeping per step.

    Either way the parameters' version counters are bumped afterwards: torch's fused Adam writes the
    weights without doing so, and the fused MLP kernels (``softac.fast.mlp``) rely on the counters
    to know when their low-precision weight copies are stale.
    """
    found = _fused_adam_state(opt)
    if found is None:
        opt.step()
        torch.autograd.graph.increment_version([p for g in opt.param_groups for p in g["params"]])
        return
    _, params, states = found
    fused_adam_(params, [p.grad for p in params], [s["exp_avg"] for s in states], [s["exp_avg_sq"] for s in states],
                [s["step"] for s in states], *adam_hyper(opt))
    torch.autograd.graph.increment_version(params)


def gradient_step(opt, loss: torch.Tensor, max_grad_norm: float | None = None) -> torch.Tensor | None:
    """Backward and step; with ``max_grad_norm``, gradients are first clipped to that global norm (returned).

    ``opt`` may be a list of optimizers over disjoint parameters whose losses were summed into ``loss``:
    one backward pass then serves them all (each still takes its own step).
    """
    opts = list(opt) if isinstance(opt, (list, tuple)) else [opt]
    for o in opts:
        for group in o.param_groups:  # zero_grad(set_to_none=True) without its per-call overhead
            for p in group["params"]:
                p.grad = None
    loss.backward()
    norm = None
    if max_grad_norm is not None:
        norm = nn.utils.clip_grad_norm_([p for o in opts for g in o.param_groups for p in g["params"]], max_grad_norm)
    for o in opts:
        optimizer_step(o)
    return norm


def simultaneous_gradient_steps(steps: list[tuple]) -> None:
    """Each ``(optimizer or list of optimizers, loss)`` takes its step on the gradient of its loss, all
    gradients taken at the current parameters (before any step), as in one graph of the original SAC code.

    Where the optimizers' parameters are disjoint that is one backward pass of the summed losses; where a
    parameter is trained by two of them (a shared encoder that the actor's loss also trains), each loss
    gets its own ``autograd.grad`` first, so neither sees the other's step.
    """
    groups = [(list(o) if isinstance(o, (list, tuple)) else [o], loss) for o, loss in steps]
    params = [[p for o in opts for g in o.param_groups for p in g["params"]] for opts, _ in groups]
    flat = [id(p) for ps in params for p in ps]
    if len(flat) == len(set(flat)):
        gradient_step([o for opts, _ in groups for o in opts], sum(loss for _, loss in groups))
        return
    grads = [torch.autograd.grad(loss, ps, retain_graph=True, allow_unused=True)
             for (_, loss), ps in zip(groups, params)]
    for (opts, _), ps, gs in zip(groups, params, grads):
        for p, g in zip(ps, gs):
            p.grad = g
        for o in opts:
            optimizer_step(o)


def fast_update(learner):
    """The update ``learner`` runs on the fast path, as its registry entry (softac.learners) says: its pure step
    over ``softac.losses``, or its hand-written update where that is the default (``softac.fast.HAND_WRITTEN``) or
    all it has; None where neither fits its nets and optimisers (an image encoder, the plain fp32 modules), and
    its update then runs through the nets' modules."""
    entry = LEARNERS[learner.cfg.name]
    if entry.hand_written is not None and (entry.step is None or entry.name in fast.HAND_WRITTEN
                                           or variant(learner.cfg) in fast.HAND_WRITTEN):
        update = fast.hand_written_update(learner)
        if update is not None or entry.step is None:
            return update
    step = entry.step_class
    return step(learner) if step is not None and step.fits(learner) else None


def check_frames_centred(cfg, obs_space) -> None:
    """``algo.frames_centred`` centres the frames a CNN reads: a learner none of whose nets reads an image frame
    stack is refused (a one-line error), rather than silently ignoring the setting."""
    read = dict.fromkeys(resolve_keys(obs_space, cfg.actor_keys) + resolve_keys(obs_space, cfg.critic_keys))
    if cfg.frames_centred and not any(is_image_leaf(obs_space[k]) for k in read):
        raise ConfigError(f"algo.frames_centred=true centres the frames a CNN reads, and no network reads an image "
                          f"frame stack (their leaves: {', '.join(read)}); set it to false")


def autocast(device: torch.device, precision: str):
    """bf16 autocast for the matmuls (fp32 master weights; losses are computed on .float() outputs)."""
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


def obs_to_tensor(obs: dict, device: torch.device) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(v, device=device) for k, v in obs.items()}
