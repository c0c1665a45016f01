"""softac: Soft Actor-Critic and its baselines for continuous control, fast on a CPU."""

from softac.threads import passive_openmp_waits

# Before anything below imports torch: its OpenMP runtime reads the wait policy once, when it is loaded.
passive_openmp_waits()

from softac.agent import DDPG, PPO, SAC, SARSA, TD3, Agent, evaluate_policy, load
from softac.callbacks import Callback, CallbackList, EveryNSteps, StopTrainingOnRewardThreshold
from softac.config import Config, ConfigError, EnvConfig, RunConfig, SACConfig, BufferConfig, load_config
from softac.train import Results, train

__version__ = "0.1.0"
__all__ = ["SAC", "TD3", "DDPG", "PPO", "SARSA", "Agent", "load", "evaluate_policy",
           "Callback", "CallbackList", "EveryNSteps", "StopTrainingOnRewardThreshold",
           "Config", "ConfigError", "EnvConfig", "RunConfig", "SACConfig", "BufferConfig",
           "load_config", "train", "Results"]
