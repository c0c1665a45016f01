"""softac: Soft Actor-Critic and its baselines for continuous control, fast on a CPU."""

from softac.algos import SAC
from softac.config import Config, ConfigError, EnvConfig, RunConfig, SACConfig, BufferConfig, load_config
from softac.train import Results, train

__version__ = "0.1.0"
__all__ = ["SAC", "Config", "ConfigError", "EnvConfig", "RunConfig", "SACConfig", "BufferConfig",
           "load_config", "train", "Results"]
