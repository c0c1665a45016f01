"""A whole MLP (or ensemble of MLPs) as one autograd node with a hand-written backward.

Why: on a CPU the SAC update of 256x256 nets is dominated by per-op overhead (autograd nodes,
per-forward dtype casts, separate bias/activation kernels), not by the matmuls. ``FusedMLP``
runs the layers of an MLP forward and backward as explicit matmuls, in a compute dtype
(bfloat16 uses the AMX / AVX-512-BF16 units), from low-precision weight copies that are
refreshed only when the fp32 master weights change (once per optimizer step), and it returns
fp32 outputs and fp32 gradients for the master weights. Weight gradients are skipped when the
weights do not require grad (the actor step's frozen critics).

Layer ``l``:  z_l = h_{l-1} W_l + b_l,   h_l = act(z_l) for hidden layers, the output is z_L.
Backward:     g_{z_l} = act'(z_l) * g_{h_l},  dW_l = h_{l-1}^T g_{z_l},  db_l = sum_B g_{z_l},
              g_{h_{l-1}} = g_{z_l} W_l^T.

Weights come in two layouts: ``nn.Linear``'s ``[out, in]`` (one MLP, input ``[B, in]``) and
``EnsembleLinear``'s ``[N, in, out]`` (N MLPs, input ``[B, in]`` shared by all members or
``[N, B, in]``; output ``[N, B, out]``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

aten = torch.ops.aten

# act(z) and d act / dz applied to g; relu, tanh and elu derive from the output h, silu and gelu need z.
_FORWARD = {"relu": torch.relu_, "tanh": torch.tanh_, "elu": lambda z: F.elu(z, inplace=True),
            "silu": F.silu, "gelu": F.gelu}
_BACKWARD = {"relu": lambda g, z, h: aten.threshold_backward(g, h, 0),
             "tanh": lambda g, z, h: aten.tanh_backward(g, h),
             "elu": lambda g, z, h: aten.elu_backward(g, 1.0, 1.0, 1.0, True, h),
             "silu": lambda g, z, h: aten.silu_backward(g, z),
             "gelu": lambda g, z, h: aten.gelu_backward(g, z)}
_NEEDS_PRE = {"silu", "gelu"}
ACTIVATIONS = tuple(_FORWARD)


def _mkldnn_linear_relu_available() -> bool:
    """oneDNN's fused linear + bias + ReLU (one kernel instead of addmm then relu_, ~1.5x faster in bf16 here)."""
    try:
        x = torch.ones(2, 3, dtype=torch.bfloat16)
        y = torch.ops.mkldnn._linear_pointwise(x, torch.ones(4, 3, dtype=torch.bfloat16),
                                               torch.full((4,), -4.0, dtype=torch.bfloat16), "relu", [], "")
        return bool((y == 0).all()) and y.shape == (2, 4)
    except (AttributeError, RuntimeError, NotImplementedError):
        return False


_MKLDNN_LINEAR_RELU = _mkldnn_linear_relu_available()


def _as_reduction(w: torch.Tensor) -> bool:
    """Whether an ensemble layer with one output (the critics' Q head) runs as a multiply-and-sum instead of a
    matmul: compiled, Inductor fuses it into the kernels around it, where a [N, B, H] x [N, H, 1] matmul is a
    whole kernel launch for ~0.1 % of the FLOPs. (Eager, a bf16 elementwise pass is slower than the matmul.)"""
    return w.dim() == 3 and w.shape[-1] == 1 and torch.compiler.is_compiling()


def _layer(h: torch.Tensor, w: torch.Tensor, b: torch.Tensor, activation: str | None) -> torch.Tensor:
    """act(h W + b) (``activation`` None: no activation); in place where that saves a kernel."""
    if w.dim() == 2:  # nn.Linear layout [out, in]
        if (activation == "relu" and _MKLDNN_LINEAR_RELU and h.device.type == "cpu" and w.dtype == torch.bfloat16
                and h.is_contiguous() and not torch.compiler.is_compiling()):  # (Inductor fuses its own)
            return torch.ops.mkldnn._linear_pointwise(h, w, b, "relu", [], "")
        # (compiled, the bias goes into the kernel Inductor fuses after the matmul, with the activation)
        z = torch.mm(h, w.t()) + b if torch.compiler.is_compiling() else torch.addmm(b, h, w.t())
    else:
        if h.dim() == 2:  # one input shared by the N members
            h = h.expand(w.shape[0], *h.shape)
        if _as_reduction(w):
            z = (h.float() * w.transpose(1, 2).float()).sum(-1, keepdim=True) + b.float()
        elif torch.compiler.is_compiling():
            z = torch.bmm(h, w) + b
        else:
            z = torch.baddbmm(b, h, w)
    return z if activation is None else _FORWARD[activation](z)


def mlp_forward(activation: str, x: torch.Tensor, ws, bs) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """The MLP's fp32 output and what its backward needs: each layer's input (and pre-activation where the
    derivative needs it), in the compute dtype of ``ws``."""
    n, keep_pre = len(ws), activation in _NEEDS_PRE
    h = x.to(ws[0].dtype)
    saved = [h]
    for i, (w, b) in enumerate(zip(ws, bs)):
        if i == n - 1:
            h = _layer(h, w, b, None)
        elif keep_pre:
            z = _layer(h, w, b, None)
            h = _FORWARD[activation](z)
            saved += [z, h]
        else:
            h = _layer(h, w, b, activation)
            saved.append(h)
    return h.float(), saved


def mlp_backward(activation: str, saved: list[torch.Tensor], ws, grad_out: torch.Tensor, rows: int | None = None,
                 need_x: bool = False, need_w=True, need_b=None, x_dtype=torch.float32):
    """``(dx, dws, dbs)`` of the MLP for ``grad_out`` (fp32 gradients, None where not needed).

    ``rows`` r: only the first r rows of the batch contribute to the weight and bias gradients (the
    input gradient still covers every row). ``need_w`` / ``need_b``: one flag for all layers or one per layer.
    """
    n, keep_pre = len(ws), activation in _NEEDS_PRE
    need_w = [need_w] * n if isinstance(need_w, bool) else list(need_w)
    need_b = need_w if need_b is None else ([need_b] * n if isinstance(need_b, bool) else list(need_b))
    stride = 2 if keep_pre else 1
    # hs[i] is the input of layer i; zs[i] its pre-activation (only kept where the derivative needs it)
    hs = [saved[0]] + [saved[stride * j + stride] for j in range(n - 1)]
    zs = [None] + [saved[stride * j + 1] for j in range(n - 1)] if keep_pre else [None] * n
    g = grad_out.to(ws[0].dtype)
    sl = slice(None) if rows is None else slice(0, rows)
    if rows is not None and not need_x:  # the other rows matter nowhere: drop them up front
        g, hs = g[..., sl, :], [h[..., sl, :] for h in hs]
        zs = [z if z is None else z[..., sl, :] for z in zs]
        sl = slice(None)
    act_backward = _BACKWARD[activation]
    dws, dbs = [None] * n, [None] * n
    for i in range(n - 1, -1, -1):
        if i < n - 1:
            g = act_backward(g, zs[i + 1], hs[i + 1])
        w, h = ws[i], hs[i]
        gr, hr = g[..., sl, :], h[..., sl, :]  # the rows that train the weights
        if sl.stop is not None and g.dim() == 3:
            # (a row slice of [N, R, F] is strided per member; bmm takes a slow path on it, 2x the copy)
            gr, hr = gr.contiguous(), hr.contiguous()
        if _as_reduction(w) and h.dim() == 3:  # the Q head (see _as_reduction): sums and products, no matmuls
            gf, hf = gr.float(), hr.float()
            if need_w[i]:
                dws[i] = (hf * gf).sum(1, keepdim=True).transpose(1, 2).contiguous()
            if need_b[i]:
                dbs[i] = gf.sum(1, keepdim=True)
            if i > 0 or need_x:
                g = (g.float() * w.transpose(1, 2).float()).to(ws[0].dtype)
            continue
        if need_w[i]:
            if w.dim() == 2:
                dws[i] = torch.mm(gr.t(), hr).float()
            elif h.dim() == 2:
                # (matmul folds the members into the columns: its result is strided; the grad must be dense)
                dws[i] = torch.matmul(hr.t(), gr).to(torch.float32, memory_format=torch.contiguous_format)
            else:
                dws[i] = torch.bmm(hr.transpose(1, 2), gr).float()
        if need_b[i]:
            # (summing in the compute dtype, fp32-accumulated inside the kernel, is ~2x faster than dtype=float32)
            dbs[i] = (gr.sum(0) if w.dim() == 2 else gr.sum(1, keepdim=True)).float()
        if i > 0 or need_x:
            if w.dim() == 2:
                g = torch.mm(g, w)
            else:
                g = torch.bmm(g, w.transpose(1, 2))
                if h.dim() == 2:
                    g = g.sum(0)
    return (g.to(x_dtype) if need_x else None), dws, dbs


class _FusedMLPFunction(torch.autograd.Function):
    """Inputs: activation name, weight-gradient rows, x, then L compute weights, L compute biases, L master
    weights, L master biases.

    Weight-gradient rows ``r`` (None: all): only the first ``r`` rows of the batch contribute to the weight
    and bias gradients; the input gradient is computed for every row. That lets one pass over a stacked
    batch serve a loss that trains the weights (rows ``:r``) and a loss that only differentiates through
    the net to its input (rows ``r:``), as SAC's critic step and actor step do.

    The master tensors are only there so that autograd routes their gradients: the forward reads
    the compute copies (which equal the masters, in the compute dtype).
    """

    @staticmethod
    def forward(ctx, activation: str, rows: int | None, x: torch.Tensor, *tensors: torch.Tensor) -> torch.Tensor:
        n = len(tensors) // 4
        ws, bs = tensors[:n], tensors[n:2 * n]
        out, saved = mlp_forward(activation, x, ws, bs)
        ctx.activation, ctx.n, ctx.x_dtype, ctx.rows = activation, n, x.dtype, rows
        ctx.save_for_backward(*saved, *ws)
        return out

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        n = ctx.n
        saved = ctx.saved_tensors
        need = ctx.needs_input_grad
        dx, dws, dbs = mlp_backward(ctx.activation, list(saved[:-n]), saved[-n:], grad_out, ctx.rows, need[2],
                                    need[3 + 2 * n: 3 + 3 * n], need[3 + 3 * n: 3 + 4 * n], ctx.x_dtype)
        return (None, None, dx, *([None] * 2 * n), *dws, *dbs)


def fused_mlp(activation: str, x: torch.Tensor, masters, dtype: torch.dtype, weight_grad_rows: int | None = None,
              train: bool = True) -> torch.Tensor:
    """The MLP of ``masters`` (fp32 weights then biases, as ``FusedMLP`` holds them) on ``x`` as one autograd node,
    its matmuls in ``dtype`` from copies made here: the functional form, for a step that takes the weights as
    arguments (``softac.algos.sac_step``). ``weight_grad_rows``: as ``FusedMLP``'s; ``train`` False: the weights
    get no gradient (gradients still reach ``x``)."""
    with torch.no_grad():
        compute = [m.detach() if dtype == m.dtype else m.to(dtype) for m in masters]
    return _FusedMLPFunction.apply(activation, weight_grad_rows, x, *compute,
                                   *(masters if train else [m.detach() for m in masters]))


def native_bf16(device) -> bool:
    """Whether ``device`` has native bfloat16 matmuls (AMX or AVX-512-BF16 on a CPU, bf16 support on a GPU);
    elsewhere bf16 is emulated and slower than float32."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu" or not torch.backends.mkldnn.is_available():
        return False
    return any(getattr(torch.cpu, probe, lambda: False)() for probe in ("_is_amx_tile_supported",
                                                                          "_is_avx512_bf16_supported"))


class FusedMLP:
    """Runs the layers ``(weights[i], biases[i])`` with activation between them as one fused node.

    ``dtype`` is the matmul dtype: for float32 the master tensors are used directly; otherwise
    copies in ``dtype`` are kept and refreshed whenever a master tensor changed (its storage or
    its in-place version counter: Polyak updates, ``load_state_dict``, ``.to``, and optimizer steps
    taken through ``softac.algos.common.optimizer_step`` / ``gradient_step``). torch's fused Adam
    alone does not bump the counters: after a bare ``opt.step()`` call ``invalidate()``.
    Outputs are float32.
    """

    def __init__(self, weights: list[torch.Tensor], biases: list[torch.Tensor], activation: str,
                 dtype: torch.dtype = torch.bfloat16):
        if activation not in _FORWARD:
            raise ValueError(f"fused MLP: unknown activation {activation!r}; valid: {', '.join(ACTIVATIONS)}")
        self.weights, self.biases, self.activation, self.dtype = list(weights), list(biases), activation, dtype
        self._masters = self.weights + self.biases
        self._key: tuple | None = None
        self._copies: list[torch.Tensor] = []

    def _compute_tensors(self) -> list[torch.Tensor]:
        if self.dtype == torch.float32:
            return self._masters
        key = tuple((p.data_ptr(), p._version) for p in self._masters)
        if key != self._key:
            # Outside inference mode, so the copies can be saved for a later backward.
            with torch.inference_mode(False), torch.no_grad():
                if len(self._copies) != len(self._masters) or any(
                        c.shape != p.shape or c.device != p.device for c, p in zip(self._copies, self._masters)):
                    self._copies = [torch.empty_like(p, dtype=self.dtype) for p in self._masters]
                torch._foreach_copy_(self._copies, self._masters)  # (no_grad: no detach needed)
            self._key = tuple((p.data_ptr(), p._version) for p in self._masters)
        return self._copies

    def invalidate(self) -> None:
        """Force a refresh of the low-precision copies at the next call."""
        self._key = None

    def __call__(self, x: torch.Tensor, weight_grad_rows: int | None = None) -> torch.Tensor:
        """The MLP on ``x``; with ``weight_grad_rows`` r, only rows ``:r`` contribute weight gradients."""
        return _FusedMLPFunction.apply(self.activation, weight_grad_rows, x, *self._compute_tensors(),
                                       *self._masters)
