"""The settings of ``softac pretrain dino``: one frozen dataclass, each field documented by the string under it.

The names and defaults follow the DINO reference code's arguments (``main_dino.py``, Caron et al. 2021) where a
user of it would look for them (``epochs``, ``lr``, ``momentum_teacher``, ``local_crops_number`` ...); what differs
is said in the field's docstring (mostly: 64x64 grey frames of one task, not 224x224 ImageNet photographs).
``softac pretrain dino --keys`` prints them.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

from softac import config as C
from softac.config import ConfigError, EnvConfig, bounded
from softac.envs.tasks import pretraining_env


@dataclass(frozen=True)
class FramesConfig:
    """Where the frames come from: ``data.*``."""

    source: Literal["scripted", "random", "replay"] = "scripted"
    """``scripted``: a lane-keeping controller that reads the privileged car state, with slowly wandering steering
    noise and a random target speed per episode, so the frames show the road from on it, beside it and across it,
    at many speeds (what a learning agent sees). ``random``: uniform random actions (mostly a car spinning near the
    start). ``replay``: the frames of an existing run's replay buffer (``data.replay``)."""
    frames: int = bounded(10_000, 1)
    """Frames to collect (``scripted``, ``random``); one frame per env step (about 1 ms each here)."""
    episode_steps: int = bounded(250, 1)
    """Env steps per collected episode: each episode is a new track, so shorter episodes show more tracks."""
    seed: int = bounded(0, 0)
    """Seed of the collected episodes (tracks, noise); ``softac probe`` collects on other seeds by default."""
    replay: Optional[str] = None
    """With ``source: replay``: a run directory (or its checkpoint file) written with
    ``buffer.save_with_checkpoint: true``; every frame its replay holds is read."""
    cache: Optional[str] = None
    """The uint8 frames file (.npz): read when it exists, else collected and written there. Null:
    ``OUT_DIR/frames.npz``. Several pretrainings (or ``softac probe --data``) can share one file."""


@dataclass(frozen=True)
class DinoConfig:
    """DINO self-distillation of a ViT on the task's frames."""

    description: str = ""
    """Free text, kept with the run."""
    out_dir: str = "runs/dino"
    """The run directory: config.yaml, checkpoint.pt, pretrain.csv, frames.npz and the weights directory ``vit``."""
    env: EnvConfig = field(default_factory=pretraining_env)
    """The task whose frames are learned from (its ``image`` leaf, newest frame): ``env.racing.*`` as in training."""
    data: FramesConfig = field(default_factory=FramesConfig)
    """Where the frames come from."""
    arch: Literal["dino-vits16", "dinov2-small", "tiny"] = "dino-vits16"
    """The backbone's shape, as ``env.racing.vit_arch``: ViT-S/16 (``ViTModel``), ViT-S/14 (``Dinov2Model``, trained
    here with DINO's loss, not DINOv2's), or the 2-block test ViT."""
    patch_size: Optional[int] = bounded(None, 1)
    """Side of the backbone's patches; null: the arch's (16, DINOv2's 14). The weights directory records it, so
    ``env.racing.vit_path`` loads such a backbone whatever ``vit_arch`` says. At 64x64 a 16-pixel patch gives a
    4x4 grid and a 32-pixel local crop 2x2 patches; 8 gives 8x8 and 4x4, with 4x the tokens."""
    image_size: Optional[int] = bounded(None, 1)
    """Side of the global crops fed to the ViT, and the size its position embeddings are learned at: set it to the
    agent's ``env.racing.vit_size``. Null: the frame's size; either is rounded down to a multiple of the patch."""
    local_size: Optional[int] = bounded(None, 1)
    """Side of the local crops (DINO: 96 for 224-pixel global crops). Null: half of ``image_size``, rounded down to
    a multiple of the patch (at least one patch)."""
    global_crops_scale: tuple[float, ...] = bounded((0.5, 1.0), 0.0, 1.0, lo_open=True)
    """Area range, as fractions of the frame, of the two global crops (DINO's (0.4, 1)). Milder than DINO's: the
    teacher's sharpening can only amplify what one view tells of another, and on these frames (one road on grass)
    little is shared between far-apart crops; with DINO's crops (and batch norm in the head) the teacher's entropy
    climbed from 2.7 to 4.7 of log 256 = 5.5 in 160 steps; with these it fell, to 2.0 at step 300."""
    local_crops_scale: tuple[float, ...] = bounded((0.15, 0.5), 0.0, 1.0, lo_open=True)
    """Area range of the local crops (DINO's (0.05, 0.4)): at 64 pixels DINO's smallest, 14x14 pixels, is a patch
    of grass or road that says nothing of the rest of the frame."""
    local_crops_number: int = bounded(2, 0)
    """Local crops per frame (DINO's ViT-S/16 runs use 10). Each is a loss term against both global crops; two
    keep the global-to-global terms a third of the loss (with 6 they were a seventh) and cost less."""
    flip: bool = False
    """Random horizontal flips (DINO: p = 0.5). Off: DINO's loss makes a view's features those of the other view,
    so with flips the features would learn not to tell a left bend from a right one, nor the sign of the heading
    error and of the offset from the centre line, which is what the actor steers by. The track is not mirror
    symmetric either: CarRacing's tracks all run counter-clockwise, so most bends turn left."""
    jitter_probability: float = bounded(0.8, 0.0, 1.0)
    """Probability of the brightness and contrast jitter of each crop (DINO's colour jitter, p = 0.8, without its
    saturation and hue: the frames are grey; and without its random grayscale, a no-op here)."""
    brightness: float = bounded(0.2, 0.0)
    """Brightness jitter: pixels times a factor drawn from [1 - b, 1 + b] (DINO's 0.4). The frames hold three grey
    levels (road 0.40, grass 0.64 and 0.69); milder jitter, like the milder crops, leaves two views of a frame
    more in common (it was not tried apart from them)."""
    contrast: float = bounded(0.2, 0.0, 1.0)
    """Contrast jitter: pixels pulled to or pushed from the crop's mean by a factor in [1 - c, 1 + c] (DINO's 0.4)."""
    blur_sigma: tuple[float, ...] = bounded((0.1, 2.0), 0.0, lo_open=True)
    """Gaussian blur's sigma range in pixels of a 224-pixel crop (DINO's (0.1, 2)), scaled to each crop's size."""
    blur_probability: tuple[float, ...] = bounded((1.0, 0.1, 0.5), 0.0, 1.0)
    """Blur probability of the first global crop, the second global crop and each local crop (DINO's 1, 0.1, 0.5)."""
    solarization_probability: float = bounded(0.0, 0.0, 1.0)
    """Solarization of the second global crop (pixels above half inverted; DINO's p = 0.2). Off: the grass (0.64,
    0.69) is above half and the road (0.40) below, so solarizing turns the grass darker than the road."""
    out_dim: int = bounded(256, 1)
    """Dimension K of the DINO head's output (the prototypes). DINO's 65536 is for ImageNet's variety; for small
    data sets 256 to 1024 are the practice, and one task's 10,000 frames are a small data set."""
    hidden_dim: int = bounded(512, 1)
    """Width of the DINO head's hidden layers (DINO's 2048; with the tiny ViT the head's matmuls were most of the
    step, and 512 ran 3x faster without collapse)."""
    bottleneck_dim: int = bounded(256, 1)
    """Width of the l2-normalised bottleneck before the weight-normalised last layer (DINO's 256)."""
    head_layers: int = bounded(3, 1)
    """Linear layers of the head's MLP before the bottleneck is normalised (DINO's 3)."""
    use_bn_in_head: bool = True
    """Batch norm after each hidden layer of the head (DINO's ``use_bn_in_head``, which its ViT runs leave off).
    On: a random ViT gives nearly the same output for every frame (mean cosine 0.96 for tiny; ViT-S/16 0.65), so
    without it the student's loss is mostly that common part, and the student learns to make every frame the
    same (the teacher then goes uniform: entropy log K). Batch norm takes the common part out of the head's
    hidden layers, and what is left, the differences between frames, is what the loss trains."""
    norm_last_layer: bool = True
    """Fix the weight norm's gain of the last layer at 1 (DINO's default, which it says stabilises training)."""
    warmup_teacher_temp: float = bounded(0.02, 0.0, lo_open=True)
    """The teacher's softmax temperature at the start, raised linearly to ``teacher_temp`` (DINO's 0.04)."""
    teacher_temp: float = bounded(0.02, 0.0, lo_open=True)
    """The teacher's temperature after its warm-up (sharpening; DINO's 0.04, up to 0.07 for longer runs). Lower
    than DINO's: frames of one road differ less than ImageNet's photographs; with 0.04 (batch norm, these crops,
    no warm-ups) the teacher's entropy stayed near 4.9 of log 256 = 5.5 in a 160-step trial. With 0.02 it fell
    from 2.5 to about 0.25 per frame over a run while the batch's mean kept an entropy near 2.5 (about 12
    prototypes in use per batch of 64): sharp targets, frames spread over them."""
    warmup_teacher_temp_epochs: int = bounded(0, 0)
    """Epochs of the teacher temperature's linear warm-up (DINO: 30 of 100 epochs, with teacher_temp 0.07)."""
    student_temp: float = bounded(0.1, 0.0, lo_open=True)
    """The student's softmax temperature (DINO's 0.1)."""
    center_momentum: float = bounded(0.9, 0.0, 1.0)
    """EMA rate of the centre subtracted from the teacher's outputs (centring; DINO's 0.9)."""
    momentum_teacher: float = bounded(0.996, 0.0, 1.0)
    """The teacher's EMA rate at the start, raised to 1 along a cosine (DINO's 0.996; 0.9995 for small batches)."""
    epochs: int = bounded(20, 1)
    """Passes over the frames; every schedule runs over epochs x floor(frames / batch_size) steps (3,120 with the
    defaults; DINO itself runs 100 epochs of ImageNet). The tiny ViT ran them in 8 to 16 minutes on one thread of
    a loaded 2-core EPYC (450 to 210 frames/s). ViT-S/16 (bench/dino_pretrain.py) runs at about 10 frames/s per
    core in fp32 (20 x 10,000 frames: about 5.5 hours of one core) and at 59 frames/s on both cores of an EPYC with
    native bf16 (56 minutes)."""
    batch_size: int = bounded(64, 1)
    """Frames per step (each gives 2 global and ``local_crops_number`` local crops)."""
    lr: float = bounded(2e-3, 0.0)
    """Peak learning rate per 256 frames of batch (DINO's linear scaling rule: lr x batch_size / 256), reached
    after ``warmup_epochs`` and then lowered to ``min_lr`` along a cosine. DINO's 5e-4 is for 100 epochs of
    ImageNet; a run of a few thousand steps needs more (5e-4 at the default batch of 64)."""
    min_lr: float = bounded(1e-6, 0.0)
    """The learning rate at the end of the cosine."""
    warmup_epochs: int = bounded(2, 0)
    """Epochs of the learning rate's linear warm-up from 0 (DINO: 10 of 100)."""
    weight_decay: float = bounded(0.04, 0.0)
    """AdamW weight decay at the start (weights only: biases and norms are not decayed), raised along a cosine."""
    weight_decay_end: float = bounded(0.4, 0.0)
    """AdamW weight decay at the end (DINO's 0.4)."""
    clip_grad: float = bounded(3.0, 0.0)
    """Each parameter's gradient norm is clipped to this (DINO's per-tensor clipping); 0 is off."""
    freeze_last_layer: int = bounded(1, 0)
    """Epochs at the start during which the head's last layer is not trained (DINO's 1)."""
    precision: Literal["auto", "bf16", "fp32"] = "auto"
    """``bf16``: the forward and backward passes under bf16 autocast (fp32 weights, optimiser and loss). ``auto``:
    bf16 where the device has native bf16 matmuls (``softac.fast.resolve_precision``), else fp32."""
    device: str = "cpu"
    """Torch device of the pretraining (``cpu``, ``cuda``, ``cuda:1`` ...)."""
    threads: Optional[int] = bounded(None, 1)
    """Torch CPU threads; null keeps torch's default (all cores). A resumed run reproduces its losses with the
    same threads."""
    seed: int = bounded(0, 0)
    """Seed of the initial weights, the frame order and the crops."""
    checkpoint_every: int = bounded(200, 1)
    """Steps between checkpoints (and the weights directory ``vit``); the last step always writes both."""
    log_every: int = bounded(10, 1)
    """Steps between rows of pretrain.csv (the last step is always written)."""
    progress: bool = True
    """Show the progress bar."""


# A resumed pretraining may change how it reports and checkpoints, and how many threads compute the same step.
RESUMABLE = {"progress", "checkpoint_every", "log_every", "threads", "description"}


def pair(value: tuple[float, ...], key: str) -> tuple[float, float]:
    if len(value) != 2 or value[0] > value[1]:
        raise ConfigError(f"{key}: {list(value)} is not valid; expected [low, high] with low <= high")
    return value[0], value[1]


def _check(cfg: DinoConfig) -> DinoConfig:
    pair(cfg.global_crops_scale, "global_crops_scale")
    pair(cfg.local_crops_scale, "local_crops_scale")
    pair(cfg.blur_sigma, "blur_sigma")
    if len(cfg.blur_probability) != 3:
        raise ConfigError(f"blur_probability: {list(cfg.blur_probability)} is not valid; expected 3 probabilities "
                          f"(first global crop, second global crop, each local crop)")
    if cfg.data.source == "replay" and not cfg.data.replay:
        raise ConfigError("data.replay: data.source is replay, so name the run whose replay to read "
                          "(data.replay=RUN_DIR, a run trained with buffer.save_with_checkpoint=true)")
    if cfg.min_lr > cfg.lr * cfg.batch_size / 256:
        raise ConfigError(f"min_lr: {cfg.min_lr} is above the peak learning rate lr x batch_size / 256 = "
                          f"{cfg.lr * cfg.batch_size / 256:g}; valid: min_lr <= that")
    return cfg


def from_dict(data: dict) -> DinoConfig:
    if isinstance(data.get("env"), dict):
        data = C.moved_keys(data)  # env keys of older versions, as a training config takes them
    return _check(C.build(DinoConfig, data, ""))


def load(path: str | None, overrides=()) -> DinoConfig:
    """A YAML file (or none: the defaults) with ``key=value`` overrides."""
    data = C.read_yaml(Path(path), empty_ok=True) if path else {}
    return from_dict(C.apply_overrides(data or {}, list(overrides)))


def to_dict(cfg: DinoConfig) -> dict:
    return C.to_dict(cfg)


def keys_text() -> str:
    """Every key with its default, type and docstring, as ``softac keys`` lists a run's."""
    lines = []
    for title, cls, prefix in (("pretrain dino", DinoConfig, ""), ("data", FramesConfig, "data.")):
        lines.append(f"[{title}]")
        docs, hints = C.field_docs(cls), typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            shown = {"env": "env.* (as `softac keys` lists them)", "data": "data.* (below)"}.get(f.name, repr(default))
            lines.append(f"  {prefix}{f.name} = {shown}  ({C.describe(hints[f.name])})\n      {docs.get(f.name, '')}")
    return "\n".join(lines)
