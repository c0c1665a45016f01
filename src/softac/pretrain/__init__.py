"""Self-supervised pretraining of the agent's vision backbone on the task's own frames (``softac pretrain``).

``dino``: DINO self-distillation (Caron et al. 2021) of the ViT that ``env.racing.features: vit`` loads; ``run``:
the run directory, checkpoints and exact resume; ``frames``: the frames, collected or read from a replay, cached
as uint8; ``config``: the settings (``softac pretrain dino --keys``).
"""

from softac.pretrain.config import DinoConfig, FramesConfig
from softac.pretrain.run import PretrainResult, pretrain_dino

__all__ = ["DinoConfig", "FramesConfig", "PretrainResult", "pretrain_dino"]
