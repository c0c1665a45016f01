"""The CNN that reads a uint8 frame stack ``[B, S, H, W]`` (report 000, figure 7's role).

Frames stay uint8 in the buffer and become float in [0, 1] only here (read as x - 0.5 when
centred). Three convolutions as in the DQN Nature network (8x8/4, 4x4/2, 3x3/1), then a linear projection with LayerNorm and tanh:
the bounded, normalised features that SAC from pixels trains stably on (SAC-AE, DrQ).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

KERNELS = ((8, 4), (4, 2), (3, 1))  # (kernel, stride) of each convolution


def conv_out(size: int) -> int:
    for k, s in KERNELS:
        size = (size - k) // s + 1
    return size


def frames_to_float(x: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """uint8 frame stacks ``[B, S, H, W]`` -> ``dtype`` in [0, 1], channels_last: what the CNN reads. An update that
    reads a batch several times converts it once (``softac.algos.sac``), not in every encoder call; in the CNN's
    compute dtype, so that autocast does not cast it again in each of them (uint8 values are exact in bf16)."""
    return x.to(dtype, memory_format=torch.channels_last).mul_(1.0 / 255.0)


class NatureCNN(nn.Module):
    """uint8 ``[B, C, H, W]`` -> ``[B, out_dim]`` features in (-1, 1)."""

    def __init__(self, in_channels: int, size: int, out_dim: int = 256, channels: tuple[int, ...] = (32, 64, 64),
                 centred: bool = False):
        super().__init__()
        if len(channels) != len(KERNELS):
            raise ValueError(f"cnn_channels: expected {len(KERNELS)} widths (one per convolution), got {channels!r}")
        if conv_out(size) < 1:
            raise ValueError(f"frames of {size}x{size} are too small for the CNN (8x8/4, 4x4/2, 3x3/1): use 36 or more")
        layers: list[nn.Module] = []
        c = in_channels
        for (k, s), width in zip(KERNELS, channels):
            layers += [nn.Conv2d(c, width, k, s), nn.ReLU()]
            c = width
        # channels_last (NHWC): oneDNN's convolutions on the CPU run ~1.7x faster forward + backward in it here
        # than in NCHW, which they reorder to and from at every call (docs/notes/benchmarks-log-2026-12.md, racing).
        self.convs = nn.Sequential(*layers).to(memory_format=torch.channels_last)
        self.project = nn.Sequential(nn.Linear(c * conv_out(size) ** 2, out_dim), nn.LayerNorm(out_dim), nn.Tanh())
        self.out_dim = out_dim
        # The convolutions' compute dtype (None: the weights' float32). bfloat16 runs them under autocast: fp32 master
        # weights and gradients, bf16 products on AMX, ~2x faster forward + backward here; the projection stays fp32.
        self.compute_dtype: torch.dtype | None = None
        # Frames read as x - 0.5 (DrQ, SAC-AE) instead of x in [0, 1]. Every pixel is positive, so without it each
        # first-layer filter sees inputs of one sign: its ReLU is on or off almost everywhere at once, and most
        # filters die early in training (docs/notes/benchmarks-log-2026-12.md, racing). The convolutions have no padding, so
        # conv(x - 0.5) = conv(x) with the bias b - 0.5 * sum(w): taken as a function of w, it gives the centred
        # input's gradients too, without another pass over the batch.
        self.centred = centred

    def _input(self, x: torch.Tensor) -> torch.Tensor:
        if x.dtype == torch.uint8:
            return frames_to_float(x, self.compute_dtype or torch.float32)
        return x.contiguous(memory_format=torch.channels_last)

    def _layers(self, x: torch.Tensor) -> torch.Tensor:
        if not self.centred:
            return self.convs(x)
        first = self.convs[0]
        x = F.conv2d(x, first.weight, first.bias - 0.5 * first.weight.sum((1, 2, 3)), first.stride)
        return self.convs[1:](x)

    def _convs(self, x: torch.Tensor) -> torch.Tensor:
        if self.compute_dtype is None or self.compute_dtype == torch.float32:
            return self._layers(x)
        with torch.autocast(x.device.type, dtype=self.compute_dtype):
            h = self._layers(x)
        return h.float()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.project(self._convs(self._input(x)).flatten(1))

    @torch.no_grad()
    def feature_maps(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Each convolution's activations ``[B, C_l, H_l, W_l]``, for pictures of what the CNN sees (in fp32)."""
        x = frames_to_float(x) if x.dtype == torch.uint8 else x.float().contiguous(memory_format=torch.channels_last)
        x = x - 0.5 if self.centred else x
        maps = []
        for layer in self.convs:
            x = layer(x)
            if isinstance(layer, nn.ReLU):
                maps.append(x)
        return maps


def set_compute_dtype(module: nn.Module, dtype: torch.dtype | None) -> None:
    """Run every CNN inside ``module`` in ``dtype`` (``NatureCNN.compute_dtype``)."""
    for m in module.modules():
        if isinstance(m, NatureCNN):
            m.compute_dtype = dtype


def random_shift(frames: torch.Tensor, pad: int) -> torch.Tensor:
    """DrQ's image augmentation: each stack ``[B, S, H, W]`` moved by its own integer offset in ``[-pad, pad]``
    along each axis, the edge pixels repeated (DrQ pads by repeating the edge and crops back to H x W).
    One row gather of the uint8 frames before their conversion to float, channels_last in and out: each pixel's S
    frames are read as one S-byte word where S is 1, 2, 4 or 8 (4.5x faster than indexing H and W)."""
    b, s, h, w = frames.shape
    dev = frames.device
    shift = torch.randint(-pad, pad + 1, (b, 2), device=dev)
    rows = (torch.arange(h, device=dev) + shift[:, :1]).clamp_(0, h - 1)   # [B, H]
    cols = (torch.arange(w, device=dev) + shift[:, 1:]).clamp_(0, w - 1)   # [B, W]
    flat = (torch.arange(b, device=dev)[:, None, None] * (h * w) + rows[:, :, None] * w + cols[:, None, :]).view(-1)
    pixels = frames.permute(0, 2, 3, 1).reshape(b * h * w, s)  # a view when the stack is channels_last
    word = {1: torch.uint8, 2: torch.int16, 4: torch.int32, 8: torch.int64}.get(s) if frames.dtype == torch.uint8 else None
    out = pixels.view(word).index_select(0, flat).view(frames.dtype) if word else pixels.index_select(0, flat)
    return out.view(b, h, w, s).permute(0, 3, 1, 2)
