"""CrossQ's pieces as pure functions (Bhatt, Palenicek et al., ICLR 2024, "CrossQ: Batch Normalization in Deep
Reinforcement Learning for Greater Sample Efficiency and Simplicity").

CrossQ is SAC with batch-(re)normalised critics and no target critics. (s, a) and (s', a') come from different
distributions (a' is the current policy's action, a the replay's), so normalising each batch apart makes Q(s', a')
an out-of-distribution query; CrossQ sends the two through the critics as one batch, so the normalisation's
statistics are those of the mixture, and takes y from that same pass with the gradient stopped. The critic loss
is then SAC's J_Q (``softac.losses.sac.critic_loss``) or TQC's (``softac.losses.tqc``) unchanged.
"""

from __future__ import annotations

import torch


def joint_q(critic, obs: dict[str, torch.Tensor], action: torch.Tensor, next_obs: dict[str, torch.Tensor],
            next_action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Q(s, a) and Q(s', a') from one pass of ``critic`` over the stacked ``[(s, a); (s', a')]`` batch of 2B rows.

    Returns ``q`` with gradients (what J_Q trains) and ``next_q`` detached (what y reads: no target network, the
    online critic's own value at s' with the gradient stopped), each ``[N, B]`` (quantiles ``[N, B, M]``)."""
    b = action.shape[0]
    both = critic({k: torch.cat([obs[k], next_obs[k]]) for k in obs}, torch.cat([action, next_action]))
    return both[:, :b], both[:, b:].detach()


def batch_moments(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """mu_B and the biased var_B over the rows of ``x: [..., B, F]``, ``[..., 1, F]`` each (one pass)."""
    var, mean = torch.var_mean(x, -2, correction=0, keepdim=True)
    return mean, var


def batch_renorm(x: torch.Tensor, running_mean: torch.Tensor, running_var: torch.Tensor, training: bool,
                 renorm: bool | torch.Tensor, r_max: float = 3.0, d_max: float = 5.0, eps: float = 1e-3,
                 moments: tuple[torch.Tensor, torch.Tensor] | None = None,
                 affine: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """Batch renormalisation (Ioffe 2017) over the rows of ``x: [..., B, F]`` (per leading index: a member of a
    critic ensemble normalises over its own rows), before the learned gain and bias unless ``affine`` gives them.

    Training: x_hat = (x - mu_B) / sigma_B * r + d, with sigma_B = sqrt(var_B + eps) (biased variance) and, held
    constant for the gradient, r = clip(sigma_B / sigma, 1/r_max, r_max), d = clip((mu_B - mu) / sigma, -d_max, d_max)
    from the running mu and sigma = sqrt(var + eps); ``renorm`` False (the warm-up, while the running statistics
    are not yet trusted) is plain batch normalisation (r = 1, d = 0); a 0-dim bool tensor chooses between the two
    inside the graph (a compiled step reads the warm-up counter without a host sync). Evaluation: (x - mu) / sigma,
    so one row's output does not depend on the others. ``running_*: [..., 1, F]``; ``moments``:
    ``batch_moments(x)`` where the caller has them already; ``affine``: the learned gain and bias ``[..., 1, F]``, applied as gamma x_hat + beta
    (folded into x_hat's per-feature factors, so each element takes one multiply and one add)."""
    if not training:
        scale, offset = torch.rsqrt(running_var + eps), 0.0
        if affine is not None:
            scale, offset = scale * affine[0], affine[1]
        return (x - running_mean) * scale + offset
    mean, var = batch_moments(x) if moments is None else moments
    # 1/sigma_B and sigma_B as exp(-+ log(var_B + eps) / 2), one log per feature that both read: Inductor keeps a
    # log's (or exp's) result that several kernels read in a buffer on CPU, so these per-feature factors are
    # computed once per feature; written as sqrt and divisions they were inlined into every [N, 2B, F] loop of the
    # forward and of the backward's recomputation, a sqrt and 3-4 divisions per element (half the layer's time).
    log_var = torch.log(var + eps)
    scale, offset = torch.exp(-0.5 * log_var), 0.0
    if renorm is not False:
        running_inv_std = torch.rsqrt(running_var + eps)
        r = (torch.exp(0.5 * log_var) * running_inv_std).detach().clamp(1.0 / r_max, r_max)
        d = ((mean - running_mean) * running_inv_std).detach().clamp(-d_max, d_max)
        if isinstance(renorm, torch.Tensor):  # r = 1, d = 0 leave x_hat exactly as it is
            r, d = torch.where(renorm, r, 1.0), torch.where(renorm, d, 0.0)
        scale, offset = scale * r, d
    if affine is not None:
        scale, offset = scale * affine[0], offset * affine[0] + affine[1]
    return (x - mean) * scale + offset


@torch.no_grad()
def update_running_stats(x: torch.Tensor, running_mean: torch.Tensor, running_var: torch.Tensor,
                         momentum: float, moments: tuple[torch.Tensor, torch.Tensor] | None = None) -> None:
    """mu <- mu + momentum (mu_B - mu), var <- var + momentum (var_B - var), in place, from a training batch
    ``x: [..., B, F]`` (the biased batch variance that normalised it, as sb3-contrib's and the authors' layers keep);
    ``moments``: its ``batch_moments`` where the caller has them."""
    mean, var = batch_moments(x) if moments is None else moments
    running_mean.lerp_(mean.detach(), momentum)
    running_var.lerp_(var.detach(), momentum)


def batch_renorm_layer(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, running_mean: torch.Tensor,
                       running_var: torch.Tensor, steps: torch.Tensor, training: bool, momentum: float, warmup: int,
                       eps: float = 1e-3) -> torch.Tensor:
    """One batch-renormalisation layer of a critic ensemble, ``x: [N, B, F]`` (or a ``[B, F]`` input every member
    sees), with its gain and bias ``[N, 1, F]``: training, it normalises with the batch's statistics (renormalised
    once ``steps``, the training passes so far, reaches ``warmup``), then moves the running statistics by
    ``momentum`` and counts the pass, all in place; evaluation reads the running statistics alone. ``steps`` is a
    0-dim tensor and the warm-up test a tensor too, so the layer runs in a compiled step without a host sync."""
    if x.dim() == 2:
        x = x.expand(weight.shape[0], *x.shape)
    renorm = training and (warmup <= 0 or steps >= warmup)
    # the batch's moments once, for the normalisation and for the running statistics (computed apart, each was
    # a pass of its own over the [N, 2B, F] activations)
    moments = batch_moments(x) if training else None
    out = batch_renorm(x, running_mean, running_var, training, renorm, eps=eps, moments=moments,
                       affine=(weight, bias))
    if training:
        update_running_stats(x, running_mean, running_var, momentum, moments)
        with torch.no_grad():
            steps.add_(1)
    return out
