"""Pieces every learner uses: optimizers, gradient steps, freezing, autocast."""

from __future__ import annotations

import torch
from torch import nn

from softac.nets.encoders import frozen  # noqa: F401  (re-exported: every learner freezes its critic)


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel where torch has one (CPU and CUDA): one call instead of a per-tensor loop."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, foreach=True)


def _fused_adam_state(opt: torch.optim.Optimizer):
    """The tensors of a fused Adam's one param group when its step can be one direct kernel call, else None."""
    if type(opt) is not torch.optim.Adam or len(opt.param_groups) != 1:
        return None
    group = opt.param_groups[0]
    if (not group.get("fused") or group["amsgrad"] or group["maximize"] or group["capturable"]
            or group["differentiable"] or group.get("decoupled_weight_decay") or opt._optimizer_step_pre_hooks
            or opt._optimizer_step_post_hooks or isinstance(group["lr"], torch.Tensor)):
        return None
    params = [p for p in group["params"] if p.grad is not None]
    states = [opt.state.get(p) for p in params]
    if not params or any(not s for s in states):
        return None  # first step: let torch.optim initialise the state
    return group, params, states


def optimizer_step(opt: torch.optim.Optimizer) -> None:
    """``opt.step()``; a fused Adam goes straight to its kernel (the same ``torch._fused_adam_`` call that
    ``Adam.step`` makes, so the result is identical), skipping ~0.1 ms of Python bookkeeping per step.

    Either way the parameters' version counters are bumped afterwards: torch's fused Adam writes the
    weights without doing so, and the fused MLP kernels (``softac.nets.fused``) rely on the counters
    to know when their low-precision weight copies are stale.
    """
    found = _fused_adam_state(opt)
    if found is None:
        opt.step()
        torch.autograd.graph.increment_version([p for g in opt.param_groups for p in g["params"]])
        return
    group, params, states = found
    steps = [s["step"] for s in states]
    beta1, beta2 = group["betas"]
    torch._foreach_add_(steps, 1)
    torch._fused_adam_(params, [p.grad for p in params], [s["exp_avg"] for s in states],
                       [s["exp_avg_sq"] for s in states], [], steps, amsgrad=False, lr=group["lr"],
                       beta1=beta1, beta2=beta2, weight_decay=group["weight_decay"], eps=group["eps"],
                       maximize=False, grad_scale=None, found_inf=None)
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


def autocast(device: torch.device, precision: str):
    """bf16 autocast for the matmuls (fp32 master weights; losses are computed on .float() outputs)."""
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


def obs_to_tensor(obs: dict, device: torch.device) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(v, device=device) for k, v in obs.items()}
