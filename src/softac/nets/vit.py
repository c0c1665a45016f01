"""A frozen vision transformer (DINO ViT-S/16 or DINOv2-small) as a feature extractor (report 000 §3.5).

The backbone is Hugging Face transformers' ``ViTModel`` (DINO, ``facebook/dino-vits16``) or
``Dinov2Model`` (``facebook/dinov2-small``), loaded from a local directory (or a weights file) the
user names; nothing is downloaded. Patch embeddings are taken with a forward hook on a chosen
block, as report 000 does, average-pooled to a ``pool x pool`` grid and kept with the CLS token:
``[B, 1 + pool^2, D]`` per frame. The backbone is frozen and runs once per frame when the frame is
collected (:class:`ViTFeatures`), so the replay buffer stores features and training never
re-encodes; a small trainable :class:`FeatureHead` turns the stored tokens into features.
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

TOKEN_EPS = 1e-5  # nn.LayerNorm's: the stored tokens are what the head's LayerNorm would normalise them to
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
WEIGHT_FILES = ("model.safetensors", "pytorch_model.bin")
HUB_NAMES = {"dino-vits16": "facebook/dino-vits16", "dinov2-small": "facebook/dinov2-small"}

# The backbones' shapes: ViT-S/16 (DINO), ViT-S/14 (DINOv2), and a tiny ViT for tests built by the same code.
ARCHS = {
    "dino-vits16": ("vit", dict(hidden_size=384, num_hidden_layers=12, num_attention_heads=6, intermediate_size=1536,
                                patch_size=16, image_size=224, qkv_bias=True)),
    "dinov2-small": ("dinov2", dict(hidden_size=384, num_hidden_layers=12, num_attention_heads=6, mlp_ratio=4,
                                    patch_size=14, image_size=518)),
    "tiny": ("vit", dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
                         patch_size=16, image_size=64, qkv_bias=True)),
}


_WARNED: set = set()
RANDOM_INIT_SEED = 0


class ViTWeightsError(ValueError):
    """Missing or mismatched backbone weights, worded as one line that says what to put where."""


def _classes(kind: str):
    from transformers import Dinov2Config, Dinov2Model, ViTConfig, ViTModel

    return (ViTConfig, ViTModel) if kind == "vit" else (Dinov2Config, Dinov2Model)


def new_backbone(arch: str, **config_changes) -> tuple[nn.Module, str]:
    """``(model, kind)``: a freshly initialised ``arch`` backbone (torch's global RNG draws its weights), its
    Hugging Face config changed by ``config_changes`` (e.g. ``image_size``, the size its position embeddings are)."""
    if arch not in ARCHS:
        raise ViTWeightsError(f"vit_arch: unknown backbone {arch!r}; valid: {', '.join(ARCHS)}")
    kind, shape = ARCHS[arch]
    Config, Model = _classes(kind)
    config = Config(**{**shape, **config_changes})
    return (Model(config, add_pooling_layer=False) if kind == "vit" else Model(config)), kind


def normalise(x: torch.Tensor) -> torch.Tensor:
    """Grey pixels in [0, 1], ``[B, 1, h, w]`` -> the RGB input DINO's backbones were trained on: the grey channel
    three times, standardised with ImageNet's mean and std (pretraining here feeds its crops the same way)."""
    mean = torch.tensor(IMAGENET_MEAN, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return (x.expand(-1, 3, -1, -1) - mean) / std


def _where(arch: str, fallback: bool = True) -> str:
    hub = HUB_NAMES.get(arch, "facebook/dino-vits16")
    return (f"put the files of {hub} (config.json and {WEIGHT_FILES[0]}) in one directory, or pretrain them with "
            f"`softac pretrain dino arch={arch} out_dir=D` (D/vit), and set the env's vit_path to it (softac keys)"
            + (", or set vit_path: null for a random-init backbone" if fallback else ""))


def load_backbone(path: str | None, arch: str = "dino-vits16", quiet: bool = False) -> tuple[nn.Module, str, bool]:
    """``(model, kind, pretrained)``: a Hugging Face ViT/DINOv2 from ``path``, or random-init ``arch``."""
    if arch not in ARCHS:
        raise ViTWeightsError(f"vit_arch: unknown backbone {arch!r}; valid: {', '.join(ARCHS)}")
    kind, shape = ARCHS[arch]
    if path is None:
        if not quiet and arch not in _WARNED:
            _WARNED.add(arch)  # once per process, not once per env
            print(f"softac: no vit_path given, using a RANDOMLY INITIALISED {arch} backbone "
                  f"(its features carry no DINO semantics; to use DINO, {_where(arch, False)})", file=sys.stderr)
        # One fixed random backbone: the training envs (in any process), evaluation, export and inspect
        # must all see the same features, and none of them may move the caller's random streams.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(RANDOM_INIT_SEED)
            model, _ = new_backbone(arch)
        return model, kind, False
    p = Path(path).expanduser()
    if p.is_dir():
        cfg_file = p / "config.json"
        if not cfg_file.exists() or not any((p / w).exists() for w in WEIGHT_FILES):
            raise ViTWeightsError(f"no ViT weights in {p}: {_where(arch)}")
        import json

        model_type = json.loads(cfg_file.read_text()).get("model_type")
        if model_type not in ("vit", "dinov2"):
            raise ViTWeightsError(f"{cfg_file} describes a {model_type!r} model, not a ViT or DINOv2: {_where(arch)}")
        Config, Model = _classes(model_type)
        extra = {"add_pooling_layer": False} if model_type == "vit" else {}
        try:
            model, info = Model.from_pretrained(str(p), local_files_only=True, output_loading_info=True, **extra)
        except (OSError, ValueError, RuntimeError) as e:
            raise ViTWeightsError(f"cannot load the ViT in {p} ({str(e).splitlines()[0][:100]}): {_where(arch)}") from None
        missing = [k for k in info.get("missing_keys", []) if "pooler" not in k]
        if missing or info.get("mismatched_keys"):
            raise ViTWeightsError(f"the weights in {p} do not fit its config.json ({len(missing)} missing, "
                                  f"{len(info.get('mismatched_keys', []))} mismatched tensors): {_where(arch)}")
        return model, model_type, True
    if p.is_file():
        model, _ = new_backbone(arch)
        try:
            if p.suffix == ".safetensors":
                from safetensors.torch import load_file

                state = load_file(str(p))
            else:
                state = torch.load(p, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unreadable file gets the same one-line answer
            raise ViTWeightsError(f"{p} is not a readable weights file ({type(e).__name__}): {_where(arch)}") from None
        prefix = f"{kind}."
        state = {k[len(prefix):] if k.startswith(prefix) else k: v for k, v in state.items()}
        mine = model.state_dict()
        state = {k: v for k, v in state.items() if "pooler" not in k}
        # Shapes first: load_state_dict raises (many lines) on a size mismatch even when not strict.
        bad = [k for k, v in state.items() if k in mine and mine[k].shape != v.shape]
        missing = [k for k in mine if k not in state]
        if not bad:
            model.load_state_dict(state, strict=False)
        if missing or bad:
            raise ViTWeightsError(f"{p} does not hold {arch} weights ({len(missing)} tensors missing, "
                                  f"{len(bad)} of another shape): {_where(arch)}")
        return model, kind, True
    raise ViTWeightsError(f"no ViT weights at {p}: {_where(arch)}")


def _pool_matrix(grid: int, pool: int) -> torch.Tensor:
    """``[pool^2, grid^2]``: adaptive average pooling of a grid x grid patch map as one matmul (exports to ONNX)."""
    rows = []
    for i in range(pool):
        r0, r1 = (i * grid) // pool, -(-(i + 1) * grid // pool)
        for j in range(pool):
            c0, c1 = (j * grid) // pool, -(-(j + 1) * grid // pool)
            m = torch.zeros(grid, grid)
            m[r0:r1, c0:c1] = 1.0 / ((r1 - r0) * (c1 - c0))
            rows.append(m.flatten())
    return torch.stack(rows)


class FrozenViT(nn.Module):
    """uint8 grayscale frames ``[B, H, W]`` -> tokens ``[B, 1 + pool^2, D]`` from block ``block``'s output."""

    def __init__(self, backbone: nn.Module, kind: str, block: int = -1, pool: int = 2, image_size: int | None = None,
                 pretrained: bool = False, dtype: torch.dtype = torch.float32):
        super().__init__()
        # bf16 weights: a frame's forward at batch 1 reads every weight once, so it is bound by memory
        # traffic, and bf16 halves it (~2x faster here; tokens within ~1 % of fp32, cosine 0.99996).
        self.backbone = backbone.eval().requires_grad_(False).to(dtype)
        self.dtype = dtype
        self.kind, self.pool, self.image_size, self.pretrained = kind, pool, image_size, pretrained
        cfg = backbone.config
        self.dim, self.patch = cfg.hidden_size, cfg.patch_size
        # transformers 5 keeps ViT's blocks in ``layers``; DINOv2 (and older ViT) in ``encoder.layer``.
        layers = backbone.layers if hasattr(backbone, "layers") else backbone.encoder.layer
        if not -len(layers) <= block < len(layers):
            raise ValueError(f"vit_block: {block} is not a block of this {len(layers)}-block backbone")
        self.block = block % len(layers)
        if isinstance(pool, bool) or not isinstance(pool, int) or pool < 1:
            raise ValueError(f"vit_pool: the patch grid is pooled to pool x pool tokens, so it must be an integer "
                             f">= 1, got {pool!r}")
        if image_size is not None and (isinstance(image_size, bool) or not isinstance(image_size, int)
                                       or image_size < self.patch):
            raise ValueError(f"vit_size: frames are resized to it before the ViT, so it must be null (the frame's "
                             f"size) or an integer >= the patch size {self.patch}, got {image_size!r}")
        self._tokens: torch.Tensor | None = None
        # Report 000 takes the patch embeddings with a forward hook on a block.
        layers[self.block].register_forward_hook(self._hook)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))
        self.n_tokens = 1 + pool * pool

    @classmethod
    def build(cls, path: str | None, arch: str = "dino-vits16", block: int = -1, pool: int = 2,
              image_size: int | None = None, quiet: bool = False, dtype: torch.dtype = torch.float32) -> "FrozenViT":
        backbone, kind, pretrained = load_backbone(path, arch, quiet)
        return cls(backbone, kind, block, pool, image_size, pretrained, dtype)

    def _hook(self, module, inputs, output):
        self._tokens = output[0] if isinstance(output, tuple) else output

    def grid(self, frame_size: int) -> int:
        """Patches per side for frames of ``frame_size`` pixels (resized to ``image_size`` first, if given)."""
        return max(self.patch, (self.image_size or frame_size) // self.patch * self.patch) // self.patch

    def pixels(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 ``[B, H, W]`` -> normalised RGB ``[B, 3, h, w]`` (h, w a multiple of the patch size)."""
        x = frames.float().div(255.0).unsqueeze(1)
        size = self.image_size or frames.shape[-1]
        size = max(self.patch, size // self.patch * self.patch)
        if x.shape[-1] != size or x.shape[-2] != size:
            x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False)
        return (x.expand(-1, 3, -1, -1) - self.mean) / self.std

    def _run(self, frames: torch.Tensor, **kwargs):
        pixels = self.pixels(frames).to(self.dtype)
        extra = {"interpolate_pos_encoding": True} if self.kind == "vit" else {}
        out = self.backbone(pixel_values=pixels, **extra, **kwargs)
        return out, pixels.shape[-1] // self.patch

    @torch.no_grad()
    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """Each token standardised over its D features (a LayerNorm without its affine part): the head's
        per-token LayerNorm, computed once per frame here instead of in every pass of every update."""
        _, grid = self._run(frames)
        tokens = self._tokens  # [B, 1 (+ registers) + grid^2, D]
        cls_token, patches = tokens[:, :1], tokens[:, -grid * grid:]
        pooled = _pool_matrix(grid, self.pool).to(patches.dtype) @ patches  # [B, pool^2, D]
        return F.layer_norm(torch.cat([cls_token, pooled], dim=1).float(), (self.dim,), eps=TOKEN_EPS)

    @torch.no_grad()
    def attention(self, frames: torch.Tensor, heads: bool = False) -> torch.Tensor:
        """The last block's CLS-to-patch attention, averaged over heads: ``[B, grid, grid]`` (DINO's maps);
        ``heads``: each head's, ``[B, heads, grid, grid]`` (DINO's figures show them one by one)."""
        if getattr(self.backbone.config, "_attn_implementation", None) != "eager":
            self.backbone.set_attn_implementation("eager")
        out, grid = self._run(frames, output_attentions=True)
        att = out.attentions[-1][:, :, 0, -grid * grid:].float()  # [B, heads, grid^2]
        att = att if heads else att.mean(1, keepdim=True)
        att = att.reshape(len(frames), att.shape[1], grid, grid)
        return att if heads else att[:, 0]


class FeatureHead(nn.Module):
    """Trainable head over stored ViT tokens: ``[B, S, T, D]`` -> ``[B, out_dim]``.

    Per token LayerNorm and a linear projection to ``token_dim``, then one linear layer over the
    stack with LayerNorm and tanh, like the CNN's projection. The tokens arrive standardised
    (:meth:`FrozenViT.forward`), so the per-token LayerNorm is only its affine part, and that folds
    into the projection: ``W (g * x + b) + c = (W g) x + (W b + c)``, the same function and gradients
    as LayerNorm then Linear, with the same parameters (checkpoints load either way).
    """

    def __init__(self, stack: int, tokens: int, dim: int, out_dim: int = 256, token_dim: int = 32):
        super().__init__()
        self.tokens = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, token_dim), nn.ReLU())
        self.project = nn.Sequential(nn.Linear(stack * tokens * token_dim, out_dim), nn.LayerNorm(out_dim), nn.Tanh())
        self.out_dim = out_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        norm, linear = self.tokens[0], self.tokens[1]
        weight = linear.weight * norm.weight                    # [token_dim, D]
        bias = linear.bias + linear.weight @ norm.bias
        return self.project(F.relu(F.linear(x.float(), weight, bias)).flatten(1))


class ViTFeatures(gym.Wrapper):
    """Adds the leaf ``features``: frozen ViT tokens of each frame of ``image``, ``[S, T, D]`` (float16).

    Only the newest frame is encoded at each step (the older ones were encoded when they were new),
    so the cost is one backbone forward per env step; the buffer stores the result.
    """

    frame_stacks = ("image", "features")

    def __init__(self, env: gym.Env, vit: FrozenViT, keep_image: bool = True, image_key: str = "image"):
        super().__init__(env)
        self.vit, self.image_key, self.keep_image = vit, image_key, keep_image
        space = env.observation_space[image_key]
        self.stack = space.shape[0]
        if vit.pool > vit.grid(space.shape[-1]):
            raise ValueError(f"vit_pool: {vit.pool} is more than the {vit.grid(space.shape[-1])} patches a side of "
                             f"{space.shape[-1]}-pixel frames; lower vit_pool or raise vit_size")
        leaves = dict(env.observation_space.spaces)
        if not keep_image:
            leaves.pop(image_key)
            self.frame_stacks = ("features",)
        leaves["features"] = gym.spaces.Box(-np.inf, np.inf, (self.stack, vit.n_tokens, vit.dim), np.float16)
        self.observation_space = gym.spaces.Dict(leaves)
        self._features = np.zeros((self.stack, vit.n_tokens, vit.dim), np.float16)

    def _encode(self, frame: np.ndarray) -> np.ndarray:
        return self.vit(torch.as_tensor(frame)[None])[0].numpy().astype(np.float16)

    def _out(self, obs: dict) -> dict:
        obs = dict(obs)
        if not self.keep_image:
            obs.pop(self.image_key)
        obs["features"] = self._features.copy()
        return obs

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._features[:] = self._encode(obs[self.image_key][-1])
        return self._out(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._features[:-1] = self._features[1:]
        self._features[-1] = self._encode(obs[self.image_key][-1])
        return self._out(obs), reward, terminated, truncated, info


def frozen_vit(path: str | None, arch: str = "dino-vits16", block: int = -1, pool: int = 2,
               image_size: int | None = None) -> FrozenViT:
    """The frozen ViT an env's ``features`` leaf comes from, in fp32 and eval mode, as export, inspect and probe run
    it beside the actor (the env itself may run it in bf16)."""
    return FrozenViT.build(path, arch, block, pool, image_size, quiet=True).eval()
