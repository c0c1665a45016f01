"""Adam as the hand-written updates take it: torch's fused kernel called directly, or its equations when compiled.

The state is torch's own (``exp_avg``, ``exp_avg_sq``, ``step`` in ``opt.state``), so checkpoints and a later
``opt.step()`` read what a hand-written update wrote.
"""

from __future__ import annotations

import math

import torch


def is_plain_fused_adam(opt) -> bool:
    """Whether ``opt`` is torch's fused Adam over one param group with nothing on top (no amsgrad, hooks,
    tensor lr, ...): its step is then exactly one ``fused_adam_`` call."""
    if type(opt) is not torch.optim.Adam or len(opt.param_groups) != 1:
        return False
    g = opt.param_groups[0]
    return bool(g.get("fused")) and not (g["amsgrad"] or g["maximize"] or g["capturable"] or g["differentiable"]
                                         or g.get("decoupled_weight_decay") or opt._optimizer_step_pre_hooks
                                         or opt._optimizer_step_post_hooks or isinstance(g["lr"], torch.Tensor))


def adam_hyper(opt: torch.optim.Adam) -> tuple:
    """``(lr, beta1, beta2, eps, weight_decay)`` of a one-group Adam, in ``fused_adam_``'s order."""
    g = opt.param_groups[0]
    return g["lr"], g["betas"][0], g["betas"][1], g["eps"], g["weight_decay"]


def adam_constants(opt: torch.optim.Adam) -> tuple:
    """``(beta1, beta2, eps, weight_decay)`` of a one-group Adam: what a hand-written step may take as constants (the
    learning rate, which a schedule moves, it takes as a tensor: :class:`ScheduledInputs`)."""
    return adam_hyper(opt)[1:]


class ScheduledInputs:
    """The values a schedule moves (learning rates, SAC's target entropy), as 0-dim tensors a hand-written step
    takes as inputs: a compiled step reads them as graph inputs, not as constants it specialises on, so a new value
    at every update compiles nothing again. ``read()`` gives the current values as floats (an optimizer's
    ``param_groups[0]["lr"]``, which ``softac.schedules`` sets); each call writes only those that changed."""

    def __init__(self, read, device):
        self.read = read
        self._last = [float(v) for v in read()]
        self.tensors = tuple(torch.tensor(v, dtype=torch.float32, device=device) for v in self._last)

    def __call__(self) -> tuple[torch.Tensor, ...]:
        for i, v in enumerate(self.read()):
            if v != self._last[i]:
                self.tensors[i].fill_(v)
                self._last[i] = v
        return self.tensors


def fused_adam_(params, grads, exp_avgs, exp_avg_sqs, steps, lr, beta1, beta2, eps, weight_decay) -> None:
    """One Adam step in torch's fused kernel (the call ``Adam.step`` makes for a plain fused Adam), steps included."""
    torch._foreach_add_(steps, 1)
    torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=lr, beta1=beta1,
                       beta2=beta2, weight_decay=weight_decay, eps=eps, maximize=False, grad_scale=None,
                       found_inf=None)


def adam_(params, grads, exp_avgs, exp_avg_sqs, steps, lr, beta1, beta2, eps, weight_decay) -> None:
    """Adam in place. Eager: torch's fused kernel (the step ``Adam.step`` takes). Compiled: the same
    equations as tensor ops, which Inductor fuses into the update's kernels (it cannot trace the fused one):
        m <- b1 m + (1 - b1) g,   v <- b2 v + (1 - b2) g^2,
        theta <- theta - lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)."""
    if not torch.compiler.is_compiling():
        fused_adam_(params, grads, exp_avgs, exp_avg_sqs, steps, lr, beta1, beta2, eps, weight_decay)
        return
    torch._foreach_add_(steps, 1)
    step_size, bias_correction2_sqrt = bias_corrections(torch.stack(steps), lr, beta1, beta2)
    for i, (p, g, m, v) in enumerate(zip(params, grads, exp_avgs, exp_avg_sqs)):
        if weight_decay:
            g = g + weight_decay * p
        m.lerp_(g, 1 - beta1)
        v.mul_(beta2).addcmul_(g, g, value=1 - beta2)
        denom = v.sqrt() / bias_correction2_sqrt[i] + eps
        p.sub_(m / denom * step_size[i])


def bias_corrections(t: torch.Tensor, lr, beta1: float, beta2: float) -> tuple[torch.Tensor, torch.Tensor]:
    """lr / (1 - b1^t) and sqrt(1 - b2^t) for the step counts ``t: [P]`` of P tensors, as b^t = exp(t log b).

    Why this form: a per-tensor 0-dim ``b ** t`` is inlined by Inductor into that tensor's loop, one powf per
    vector of 16 elements (~0.5 ms of a 400x300 critic's Adam); a result with an exp that several kernels read is
    kept in a buffer on CPU, so these are computed once an update and each loop loads two numbers."""
    def power(beta: float) -> torch.Tensor:
        return torch.exp(t * math.log(beta)) if beta > 0 else torch.zeros_like(t)

    return lr / (1 - power(beta1)), (1 - power(beta2)).sqrt()


def adam_tensors(opt: torch.optim.Adam, params: list[torch.Tensor]):
    """``(exp_avgs, exp_avg_sqs, steps)`` of ``params`` in ``opt``'s state, created as torch's fused Adam
    creates them on its first step (so checkpoints and a later ``opt.step()`` read them unchanged)."""
    for p in params:
        if not opt.state.get(p):
            opt.state[p] = {"step": torch.zeros((), dtype=torch.float32, device=p.device),
                            "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                            "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format)}
    states = [opt.state[p] for p in params]
    return [s["exp_avg"] for s in states], [s["exp_avg_sq"] for s in states], [s["step"] for s in states]
