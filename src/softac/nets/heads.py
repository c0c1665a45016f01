"""The actor (squashed Gaussian) and the critic ensemble (N Q-functions evaluated as one batched net)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from softac.losses.crossq import batch_renorm_layer
from softac.losses.sac import squashed_gaussian_log_prob
from softac.nets.encoders import ACTIVATIONS, frozen, mlp
from softac.nets.fused import FusedMLP


class SquashedGaussianActor(nn.Module):
    """pi(a|s): u ~ N(mu(s), sigma(s)^2), a = tanh(u); log sigma clamped to [log_std_min, log_std_max]."""

    def __init__(self, encoder: nn.Module, action_dim: int, hidden: tuple[int, ...], activation: str = "relu",
                 log_std_min: float = -20.0, log_std_max: float = 2.0):
        super().__init__()
        self.encoder = encoder
        self.trunk = mlp([encoder.out_dim, *hidden], activation, out_activation=True)
        self.head = nn.Linear(hidden[-1] if hidden else encoder.out_dim, 2 * action_dim)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max
        self.activation = activation
        self.fused: FusedMLP | None = None

    def use_fused(self, dtype: torch.dtype | None) -> "SquashedGaussianActor":
        """Run trunk and head as one fused node with matmuls in ``dtype`` (None: the plain modules)."""
        linears = [m for m in self.trunk if isinstance(m, nn.Linear)] + [self.head]
        self.fused = None if dtype is None else FusedMLP([m.weight for m in linears], [m.bias for m in linears],
                                                         self.activation, dtype)
        return self

    def forward(self, obs: dict[str, torch.Tensor], fused: bool = True,
                features: dict[str, torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """mu(s) and the clamped log sigma(s), ``[B, A]`` each (``features``: leaves of ``obs`` already encoded by
        this actor's encoders, see ``LeafEncoder.forward``)."""
        x = self.encoder(obs, features)
        if fused and self.fused is not None:
            out = self.fused(x)
        else:
            out = self.head(self.trunk(x)).float()
        mean, log_std = out.chunk(2, dim=-1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)

    def sample(self, obs, noise: torch.Tensor | None = None,
               features: dict[str, torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised a = tanh(mu + sigma * eps) and its log-prob, ``[B, A]`` and ``[B]`` (``noise``:
        eps drawn by the caller, else a fresh standard normal; ``features``: as ``forward``'s)."""
        mean, log_std = self(obs, features=features)
        u = mean + log_std.exp() * (torch.randn_like(mean) if noise is None else noise)
        return torch.tanh(u), squashed_gaussian_log_prob(mean, log_std, u)

    def act(self, obs, deterministic: bool = False) -> torch.Tensor:
        """The deployed policy: tanh(mu) when deterministic, else a sample.

        Always the plain fp32 layers: for the one observation of an env step they cost ~4 us a layer
        here, a bf16 kernel ~60 us (its fixed cost), and the deployed actor needs no bf16 weights.
        """
        mean, log_std = self(obs, fused=False)
        if deterministic:
            return torch.tanh(mean)
        return torch.tanh(mean + log_std.exp() * torch.randn_like(mean))


class DeterministicActor(nn.Module):
    """mu(s) = tanh(f(s)): the deterministic policy of DDPG and TD3, actions in [-1, 1]."""

    def __init__(self, encoder: nn.Module, action_dim: int, hidden: tuple[int, ...], activation: str = "relu"):
        super().__init__()
        self.encoder = encoder
        self.net = mlp([encoder.out_dim, *hidden, action_dim], activation)
        self.activation = activation
        self.fused: FusedMLP | None = None

    def use_fused(self, dtype: torch.dtype | None) -> "DeterministicActor":
        """Run the MLP as one fused node with matmuls in ``dtype`` (None: the plain modules)."""
        linears = [m for m in self.net if isinstance(m, nn.Linear)]
        self.fused = None if dtype is None else FusedMLP([m.weight for m in linears], [m.bias for m in linears],
                                                         self.activation, dtype)
        return self

    def forward(self, obs: dict[str, torch.Tensor], fused: bool = True) -> torch.Tensor:
        x = self.encoder(obs)
        return torch.tanh(self.fused(x) if fused and self.fused is not None else self.net(x).float())

    def act(self, obs, deterministic: bool = True) -> torch.Tensor:
        """The deployed policy is mu(s) itself (exploration noise belongs to training); plain fp32 layers,
        the cheaper path for the one observation of an env step."""
        return self(obs, fused=False)


class EnsembleLinear(nn.Module):
    """N independent linear layers applied as one batched matmul: ``[N, B, in] -> [N, B, out]``."""

    def __init__(self, n: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(n, 1, out_features))
        bound = 1.0 / math.sqrt(in_features)  # nn.Linear's default init, per member
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:
            # The same input for every member: one [B, in] x [in, N*out] product instead of N.
            n, i, o = self.weight.shape
            y = x @ self.weight.permute(1, 0, 2).reshape(i, n * o)
            return y.reshape(x.shape[0], n, o).transpose(0, 1) + self.bias
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over the features of each of N members, with each member's own gain and bias: ``[N, B, F]``."""

    def __init__(self, n: int, features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(n, 1, features))
        self.bias = nn.Parameter(torch.zeros(n, 1, features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.layer_norm(x, x.shape[-1:]) * self.weight + self.bias


class EnsembleBatchRenorm(nn.Module):
    """Batch renormalisation of each of N members over its own rows, with its own gain, bias and running statistics
    (``softac.losses.crossq.batch_renorm``): ``[N, B, F]``, or a shared ``[B, F]`` input seen by every member.
    In training mode it normalises with the batch's statistics and moves the running ones (``momentum``); the
    first ``warmup`` training passes are plain batch normalisation, then r and d correct toward the running
    statistics (CrossQ's 100k). In eval mode it reads the running statistics alone."""

    def __init__(self, n: int, features: int, momentum: float = 0.01, warmup: int = 100_000, eps: float = 1e-3):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(n, 1, features))
        self.bias = nn.Parameter(torch.zeros(n, 1, features))
        self.register_buffer("running_mean", torch.zeros(n, 1, features))
        self.register_buffer("running_var", torch.ones(n, 1, features))
        # Training passes so far: a buffer, so a checkpoint resumes the warm-up where it was.
        self.register_buffer("steps", torch.zeros((), dtype=torch.int64))
        self.momentum, self.warmup, self.eps = momentum, warmup, eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return batch_renorm_layer(x, self.weight, self.bias, self.running_mean, self.running_var, self.steps,
                                  self.training, self.momentum, self.warmup, self.eps)


_ACTIVATION_FNS = {"relu": F.relu, "tanh": torch.tanh, "elu": F.elu, "gelu": F.gelu, "silu": F.silu}


def _ensemble_linear(h: torch.Tensor, w: torch.Tensor, b: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``h W + b`` per member, ``[N, B, in] -> [N, B, out]`` in fp32, the product in ``dtype`` (bf16: the CPU's
    bfloat16 units, as the fused kernels' ``algo.precision: bf16``)."""
    if dtype == torch.float32:
        return torch.baddbmm(b, h, w)
    return torch.bmm(h.to(dtype), w.to(dtype)).float() + b


def batch_renorm_mlp(activation: str, x: torch.Tensor, params, stats, training: bool, momentum: float, warmup: int,
                     eps: float = 1e-3, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """CrossQ's critic ensemble as a pure function of its tensors: per layer l, batch renormalisation
    (``softac.losses.crossq.batch_renorm_layer``), then the N members' linear layer, then the activation (not after
    the last). ``params``: per layer its renormalisation's gain and bias then the linear weight ``[N, in, out]`` and
    bias ``[N, 1, out]`` (``QEnsemble.batch_renorm_tensors``); ``stats``: per layer its running mean, running
    variance and training-pass count, moved in place in training mode. ``x: [B, in]`` -> ``[N, B, outputs]``, fp32;
    ``dtype``: the matmuls' (the normalisation, its statistics and the activations stay fp32)."""
    n_layers = len(params) // 4
    h = x
    for j in range(n_layers):
        gain, shift, w, b = params[4 * j:4 * j + 4]
        h = batch_renorm_layer(h, gain, shift, *stats[3 * j:3 * j + 3], training, momentum, warmup, eps)
        h = _ensemble_linear(h, w, b, dtype)
        if j < n_layers - 1:
            h = _ACTIVATION_FNS[activation](h)
    return h


class QEnsemble(nn.Module):
    """Q_i(s, a) for i = 1..N, all members in one batched MLP; returns ``q: [N, B]``, or with ``n_quantiles`` M
    the quantiles of each member's return distribution (TQC), ``[N, B, M]``. ``layer_norm``: LayerNorm after
    each hidden linear layer, before its activation (DroQ's placement). ``batch_renorm``: ``(momentum, warmup)`` of
    CrossQ's batch renormalisation of the input and of each hidden layer's activations (the authors' and
    sb3-contrib's placement); its train/eval mode is the module's."""

    def __init__(self, encoder: nn.Module, action_dim: int, hidden: tuple[int, ...], n_critics: int = 2,
                 activation: str = "relu", n_quantiles: int | None = None, layer_norm: bool = False,
                 batch_renorm: tuple[float, int] | None = None):
        super().__init__()
        self.encoder = encoder
        sizes = [encoder.out_dim + action_dim, *hidden, n_quantiles or 1]
        layers: list[nn.Module] = []
        if batch_renorm is not None:
            layers.append(EnsembleBatchRenorm(n_critics, sizes[0], *batch_renorm))
        for j, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(EnsembleLinear(n_critics, a, b))
            if j < len(sizes) - 2:
                if layer_norm:
                    layers.append(EnsembleLayerNorm(n_critics, b))
                layers.append(ACTIVATIONS[activation]())
                if batch_renorm is not None:
                    layers.append(EnsembleBatchRenorm(n_critics, b, *batch_renorm))
        self.net = nn.Sequential(*layers)
        self.n_critics, self.n_quantiles, self.layer_norm = n_critics, n_quantiles, layer_norm
        self.batch_renorm = batch_renorm
        self.activation = activation
        self.fused: FusedMLP | None = None
        self.matmul_dtype = torch.float32  # batch_renorm: its matmuls' dtype (use_fused sets it)

    def _out(self, out: torch.Tensor) -> torch.Tensor:
        """The net's ``[N, B, outputs]`` as Q ``[N, B]`` or as quantiles ``[N, B, M]``."""
        return out if self.n_quantiles else out.squeeze(-1)

    def use_fused(self, dtype: torch.dtype | None) -> "QEnsemble":
        """Run the N member MLPs as one fused node with matmuls in ``dtype`` (None: the plain modules). The fused
        kernels have no layer norm or batch renormalisation: critics with one keep the plain modules (and the
        autograd update); batch-renormalised ones run their matmuls in ``dtype`` (``batch_renorm_mlp``)."""
        linears = [m for m in self.net if isinstance(m, EnsembleLinear)]
        self.fused = None if dtype is None or self.layer_norm or self.batch_renorm else FusedMLP(
            [m.weight for m in linears], [m.bias for m in linears], self.activation, dtype)
        # Batch-renormalised critics take the fused kernels' matmul dtype in their own pure forward.
        self.matmul_dtype = dtype or torch.float32
        return self

    def batch_renorm_tensors(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """CrossQ's critics as ``batch_renorm_mlp`` reads them: ``(params, stats)``, per layer the renormalisation's
        gain and bias and the linear weight and bias, and the renormalisation's running mean, variance and count
        (the modules' own parameters and buffers, so a step that writes them writes the module)."""
        norms = [m for m in self.net if isinstance(m, EnsembleBatchRenorm)]
        linears = [m for m in self.net if isinstance(m, EnsembleLinear)]
        params = [t for n, lin in zip(norms, linears) for t in (n.weight, n.bias, lin.weight, lin.bias)]
        return params, [t for n in norms for t in (n.running_mean, n.running_var, n.steps)]

    def _plain(self, x: torch.Tensor) -> torch.Tensor:
        """The member MLPs on ``x`` through the modules' weights: batch-renormalised critics through the same pure
        function as the single-source step (in the module's train/eval mode), else the ``nn.Sequential``."""
        if self.batch_renorm is None:
            return self.net(x).float()
        return batch_renorm_mlp(self.activation, x, *self.batch_renorm_tensors(), self.training,
                                *self.batch_renorm_settings())

    def batch_renorm_settings(self) -> tuple[float, int, float, torch.dtype]:
        """``batch_renorm_mlp``'s constants for CrossQ's critics: momentum, warm-up, eps, matmul dtype."""
        norm = next(m for m in self.net if isinstance(m, EnsembleBatchRenorm))
        return norm.momentum, norm.warmup, norm.eps, self.matmul_dtype

    def forward(self, obs: dict[str, torch.Tensor], action: torch.Tensor,
                features: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        """``q: [N, B]`` or quantiles ``[N, B, M]`` (``features``: leaves of ``obs`` already encoded by the critics'
        encoders, see ``LeafEncoder.forward``)."""
        x = torch.cat([self.encoder(obs, features), action], dim=-1)
        if self.fused is not None:
            return self._out(self.fused(x))
        return self._out(self._plain(x))

    def q_and_policy_q(self, obs: dict[str, torch.Tensor], action: torch.Tensor,
                       policy_action: torch.Tensor,
                       features: dict[str, torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``Q(s, a)`` and ``Q(s, a~)`` on the same weights, each ``[N, B]`` (quantiles: ``[N, B, M]``).

        ``Q(s, a)`` trains the critic (gradients reach its weights); ``Q(s, a~)`` is for the actor's loss:
        gradients reach ``a~`` only, as if the critic were frozen. On the fused path both are one pass over
        the 2B stacked rows (a pass at 256 rows costs nearly what one at 512 does: it is overhead-bound);
        the plain path runs the two passes, the second with the weights frozen (``features``: as ``forward``'s).
        """
        features = self.encoder(obs, features)
        if self.fused is None:
            q = self._out(self._plain(torch.cat([features, action], dim=-1)))
            with frozen(self):
                q_pi = self._out(self._plain(torch.cat([features.detach(), policy_action], dim=-1)))
            return q, q_pi
        x = torch.cat([torch.cat([features, action], dim=-1), torch.cat([features.detach(), policy_action], dim=-1)])
        q_both = self._out(self.fused(x, weight_grad_rows=action.shape[0]))
        return q_both[:, :action.shape[0]], q_both[:, action.shape[0]:]
