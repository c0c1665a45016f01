"""DINO: self-distillation with no labels (Caron et al. 2021), on the task's own grey frames.

A student and a teacher of the same architecture (the Hugging Face ``ViTModel`` / ``Dinov2Model`` the agent loads,
each with a DINO projection head) see different crops of one frame. The teacher sees the two global crops, the
student all ``2 + n`` crops; the student is trained to match the teacher's output distribution on every crop pair
that is not the same view (eq. 1 of the paper, :func:`dino_loss`)::

    min_theta_s  sum_{x in {x1g, x2g}}  sum_{x' in V, x' != x}  H(P_t(x), P_s(x'))

    P_s(x) = softmax(g_s(x) / tau_s),   P_t(x) = softmax((g_t(x) - c) / tau_t),   H(a, b) = -a . log b

The teacher gets no gradient: its weights are an exponential moving average of the student's,
``theta_t <- lambda theta_t + (1 - lambda) theta_s`` (:func:`ema_update`), with lambda raised from
``momentum_teacher`` to 1 along a cosine. Collapse is avoided by centring and sharpening the teacher's output:
the centre ``c <- m c + (1 - m) mean(g_t(x))`` over the batch (:func:`update_center`) and a low teacher temperature
``tau_t`` (warmed up linearly). The learning rate (after a linear warm-up) and the weight decay follow cosines too
(:func:`cosine_schedule`). What is kept is the teacher's backbone, as DINO's evaluations use it.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn
from torch.nn import functional as F

from softac import schedules
from softac.nets.vit import ARCHS, new_backbone, normalise


# --------------------------------------------------------------------------- schedules
def cosine_schedule(step: int, total: int, base: float, final: float, warmup: int = 0, start: float = 0.0) -> float:
    """DINO's ``cosine_scheduler`` at ``step`` of ``total``: linear from ``start`` (step 0) to ``base`` over the first
    ``warmup`` steps, then ``final + (base - final) (1 + cos(pi (step - warmup) / (total - warmup))) / 2``, which is
    ``base`` right after the warm-up and ``final`` at ``step = total``."""
    if step < warmup:
        return schedules.value("linear", start, base, step / warmup)
    if total <= warmup:
        return base
    return schedules.value("cosine", base, final, (step - warmup) / (total - warmup))


def teacher_temperature(step: int, warmup: int, start: float, end: float) -> float:
    """The teacher's temperature: linear from ``start`` to ``end`` over ``warmup`` steps, then ``end`` (DINO)."""
    return end if step >= warmup else start + (end - start) * step / warmup


# --------------------------------------------------------------------------- loss
def dino_loss(student: torch.Tensor, teacher: torch.Tensor, center: torch.Tensor, student_temp: float,
              teacher_temp: float) -> torch.Tensor:
    """Eq. 1: the mean over crop pairs (teacher view i, student view v), v != i, of the cross-entropy
    ``-sum_k P_t(x_i)_k log P_s(x_v)_k``, averaged over the batch.

    ``student``: ``[V, B, K]`` head outputs of all V crops (the 2 global ones first); ``teacher``: ``[G, B, K]`` of
    the G global crops, which are student views 0..G-1; ``center``: ``[K]``."""
    log_p_student = F.log_softmax(student.float() / student_temp, dim=-1)
    p_teacher = F.softmax((teacher.float() - center) / teacher_temp, dim=-1).detach()
    total, terms = student.new_zeros((), dtype=torch.float32), 0
    for i in range(teacher.shape[0]):
        for v in range(student.shape[0]):
            if v == i:
                continue  # a view is not its own target
            total = total + torch.sum(-p_teacher[i] * log_p_student[v], dim=-1).mean()
            terms += 1
    return total / terms


@torch.no_grad()
def update_center(center: torch.Tensor, teacher: torch.Tensor, momentum: float) -> torch.Tensor:
    """``c <- m c + (1 - m) mean(g_t)``, the mean over the batch and the global crops of ``teacher`` ``[G, B, K]``."""
    return center * momentum + teacher.float().mean(dim=(0, 1)) * (1.0 - momentum)


@torch.no_grad()
def ema_update(teacher: nn.Module, student: nn.Module, momentum: float) -> None:
    """``theta_t <- m theta_t + (1 - m) theta_s`` for every parameter (the teacher is the student's EMA)."""
    t = [p for p in teacher.parameters()]
    s = [p.detach() for p in student.parameters()]
    torch._foreach_mul_(t, momentum)
    torch._foreach_add_(t, s, alpha=1.0 - momentum)


# --------------------------------------------------------------------------- networks
class DINOHead(nn.Module):
    """DINO's projection head: an MLP (GELU, with batch norm after each hidden layer when ``use_bn``) to a
    ``bottleneck_dim`` vector, l2-normalised, then a weight-normalised linear layer without bias to the ``out_dim``
    prototypes (its gain fixed at 1 when ``norm_last_layer``)."""

    def __init__(self, in_dim: int, out_dim: int, hidden_dim: int = 2048, bottleneck_dim: int = 256,
                 layers: int = 3, norm_last_layer: bool = True, use_bn: bool = False):
        super().__init__()
        dims = [in_dim] + [hidden_dim] * (layers - 1) + [bottleneck_dim]
        mlp: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(dims, dims[1:])):
            mlp.append(nn.Linear(a, b))
            if i < len(dims) - 2:
                if use_bn:
                    mlp.append(nn.BatchNorm1d(b))
                mlp.append(nn.GELU())
        self.mlp = nn.Sequential(*mlp)
        for m in self.mlp:
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)
        self.last_layer = nn.utils.parametrizations.weight_norm(nn.Linear(bottleneck_dim, out_dim, bias=False))
        gain = self.last_layer.parametrizations.weight.original0
        with torch.no_grad():
            gain.fill_(1.0)
        gain.requires_grad_(not norm_last_layer)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.normalize(self.mlp(x), dim=-1, p=2)
        return self.last_layer(x)


class DINOModel(nn.Module):
    """A backbone and its head: crops -> CLS token (after the backbone's final norm) -> head outputs ``[N, K]``.

    Crops of one size go through the backbone together, as DINO's ``MultiCropWrapper`` does."""

    def __init__(self, backbone: nn.Module, kind: str, head: DINOHead):
        super().__init__()
        self.backbone, self.kind, self.head = backbone, kind, head

    def embed(self, pixels: torch.Tensor) -> torch.Tensor:
        extra = {"interpolate_pos_encoding": True} if self.kind == "vit" else {}
        return self.backbone(pixel_values=pixels, **extra).last_hidden_state[:, 0]

    def forward(self, crops: list[torch.Tensor]) -> torch.Tensor:
        cls = [self.embed(c) for c in crops]
        return self.head(torch.cat(cls).float())


def build_models(cfg, image_size: int) -> tuple[DINOModel, DINOModel]:
    """Student and teacher, the teacher starting as a copy of the student (DINO), the weights drawn from
    ``cfg.seed``; the backbone's position embeddings are learned at ``image_size``."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        backbone, kind = new_backbone(cfg.arch, image_size=image_size, patch_size=patch_size(cfg))
        head = DINOHead(backbone.config.hidden_size, cfg.out_dim, cfg.hidden_dim, cfg.bottleneck_dim,
                        cfg.head_layers, cfg.norm_last_layer, cfg.use_bn_in_head)
    student = DINOModel(backbone, kind, head)
    teacher = copy.deepcopy(student).requires_grad_(False)
    return student, teacher


def patch_size(cfg) -> int:
    return cfg.patch_size or ARCHS[cfg.arch][1]["patch_size"]


def crop_sizes(cfg, frame_size: int) -> tuple[int, int]:
    """The global and local crops' sides: multiples of the patch, at least one patch."""
    patch = patch_size(cfg)
    g = max(patch, (cfg.image_size or frame_size) // patch * patch)
    local = max(patch, (cfg.local_size or g // 2) // patch * patch)
    return g, local


def param_groups(model: nn.Module) -> list[dict]:
    """AdamW groups as DINO's: weights decayed, biases and norms (1-d tensors) not."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (no_decay if name.endswith(".bias") or p.ndim == 1 else decay).append(p)
    return [{"params": decay}, {"params": no_decay, "weight_decay": 0.0}]


def clip_gradients(model: nn.Module, clip: float) -> None:
    """DINO's clipping: each parameter's gradient scaled down to norm ``clip`` where it is larger."""
    for p in model.parameters():
        if p.grad is not None:
            norm = p.grad.norm(2)
            p.grad.mul_(torch.clamp(clip / (norm + 1e-6), max=1.0))


# --------------------------------------------------------------------------- multi-crop
def _resized_crops(x: torch.Tensor, size: int, scale: tuple[float, float], gen: torch.Generator,
                   flip: bool) -> torch.Tensor:
    """Random resized crops of ``x`` ``[B, 1, H, W]`` to ``size`` (bilinear), one per frame: area a fraction of
    ``scale`` of the frame, aspect ratio in [3/4, 4/3] (log-uniform), placed uniformly where it fits."""
    b = x.shape[0]
    area = torch.empty(b).uniform_(*scale, generator=gen)
    log_ratio = torch.empty(b).uniform_(math.log(3 / 4), math.log(4 / 3), generator=gen)
    ratio = log_ratio.exp()
    w = torch.sqrt(area * ratio).clamp(max=1.0)  # fractions of the frame's side
    h = torch.sqrt(area / ratio).clamp(max=1.0)
    cx = (torch.rand(b, generator=gen) * 2 - 1) * (1 - w)  # centre in [-1, 1] coordinates, inside the frame
    cy = (torch.rand(b, generator=gen) * 2 - 1) * (1 - h)
    sx = w * (torch.where(torch.rand(b, generator=gen) < 0.5, -1.0, 1.0) if flip else 1.0)
    theta = torch.zeros(b, 2, 3)
    theta[:, 0, 0], theta[:, 0, 2], theta[:, 1, 1], theta[:, 1, 2] = sx, cx, h, cy
    grid = F.affine_grid(theta, (b, 1, size, size), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)


def _jitter(x: torch.Tensor, p: float, brightness: float, contrast: float, gen: torch.Generator) -> torch.Tensor:
    b = x.shape[0]
    on = (torch.rand(b, generator=gen) < p).view(b, 1, 1, 1)
    fb = torch.empty(b).uniform_(1 - brightness, 1 + brightness, generator=gen).view(b, 1, 1, 1)
    fc = torch.empty(b).uniform_(1 - contrast, 1 + contrast, generator=gen).view(b, 1, 1, 1)
    y = (x * fb).clamp(0, 1)
    mean = y.mean(dim=(1, 2, 3), keepdim=True)
    y = ((y - mean) * fc + mean).clamp(0, 1)
    return torch.where(on, y, x)


def _blur(x: torch.Tensor, p: float, sigma: tuple[float, float], gen: torch.Generator) -> torch.Tensor:
    """Gaussian blur with sigma drawn per crop from ``sigma`` (pixels of a 224-pixel crop, scaled to this size)."""
    b, _, n, _ = x.shape
    on = torch.rand(b, generator=gen) < p
    s = torch.empty(b).uniform_(*sigma, generator=gen) * n / 224
    if not bool(on.any()):
        return x
    radius = max(1, math.ceil(3 * sigma[1] * n / 224))
    t = torch.arange(-radius, radius + 1, dtype=x.dtype)
    k = torch.exp(-0.5 * (t[None] / s[:, None].clamp(min=1e-3)) ** 2)
    k = k / k.sum(1, keepdim=True)  # [B, 2r + 1]
    y = F.pad(x.transpose(0, 1), (radius, radius, radius, radius), mode="reflect")  # [1, B, n + 2r, n + 2r]
    y = F.conv2d(y, k[:, None, None, :], groups=b)
    y = F.conv2d(y, k[:, None, :, None], groups=b).transpose(0, 1)
    return torch.where(on.view(b, 1, 1, 1), y, x)


def _solarize(x: torch.Tensor, p: float, gen: torch.Generator) -> torch.Tensor:
    on = (torch.rand(x.shape[0], generator=gen) < p).view(-1, 1, 1, 1)
    return torch.where(on & (x >= 0.5), 1.0 - x, x)


def multi_crop(frames: torch.Tensor, cfg, sizes: tuple[int, int], gen: torch.Generator) -> list[torch.Tensor]:
    """uint8 frames ``[B, H, W]`` -> ``2 + local_crops_number`` normalised crops ``[B, 3, s, s]``: two global crops
    (blurred with probability 1 and 0.1, the second solarised with probability 0.2) and the local ones (blurred with
    probability 0.5), each with brightness/contrast jitter, as DINO's ``DataAugmentationDINO`` on grey frames."""
    x = frames.float().div(255.0).unsqueeze(1)
    g_size, l_size = sizes
    p_blur = cfg.blur_probability
    crops = []
    for v in range(2 + cfg.local_crops_number):
        is_global = v < 2
        c = _resized_crops(x, g_size if is_global else l_size,
                           tuple(cfg.global_crops_scale if is_global else cfg.local_crops_scale), gen, cfg.flip)
        c = _jitter(c, cfg.jitter_probability, cfg.brightness, cfg.contrast, gen)
        c = _blur(c, p_blur[v] if is_global else p_blur[2], tuple(cfg.blur_sigma), gen)
        if v == 1:
            c = _solarize(c, cfg.solarization_probability, gen)
        crops.append(normalise(c))
    return crops
