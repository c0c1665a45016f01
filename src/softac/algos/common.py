"""Pieces every learner uses: optimizers, gradient steps, freezing, autocast."""

from __future__ import annotations

import contextlib

import torch
from torch import nn


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel where torch has one (CPU and CUDA): one call instead of a per-tensor loop."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, foreach=True)


def gradient_step(opt: torch.optim.Optimizer, loss: torch.Tensor, max_grad_norm: float | None = None) -> torch.Tensor | None:
    """Backward and step; with ``max_grad_norm``, gradients are first clipped to that global norm (returned)."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    norm = None
    if max_grad_norm is not None:
        norm = nn.utils.clip_grad_norm_([p for g in opt.param_groups for p in g["params"]], max_grad_norm)
    opt.step()
    return norm


@contextlib.contextmanager
def frozen(module: nn.Module):
    """Gradients flow through ``module`` to its inputs, but no weight gradients are computed for it."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def autocast(device: torch.device, precision: str):
    """bf16 autocast for the matmuls (fp32 master weights; losses are computed on .float() outputs)."""
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


def obs_to_tensor(obs: dict, device: torch.device) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(v, device=device) for k, v in obs.items()}
