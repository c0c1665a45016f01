"""softac: Soft Actor-Critic and its baselines for continuous control, fast on a CPU."""

from softac.threads import bounded_openmp_waits

# Before anything below imports torch: its OpenMP runtime reads the wait policy once, when it is loaded.
bounded_openmp_waits()


def _as_command() -> bool:
    """Whether this process is the ``softac`` command (its console script, or ``python -m softac.cli``)."""
    import os
    import sys

    argv = getattr(sys, "orig_argv", [])
    return (len(argv) > 1 and os.path.basename(argv[1]) == "softac") or argv[1:3] == ["-m", "softac.cli"]


try:
    from softac.agent import DDPG, PPO, SAC, SARSA, TD3, Agent, evaluate_policy, load
    from softac.callbacks import Callback, CallbackList, EveryNSteps, StopTrainingOnRewardThreshold
    from softac.config import Config, ConfigError, EnvConfig, RunConfig, SACConfig, BufferConfig, load_config
    from softac.train import Results, train

    if _as_command() and "-m" not in getattr(__import__("sys"), "orig_argv", [])[1:2]:
        # The console script: its module is imported here, under this Ctrl-C handling, before the command runs.
        # (Not under ``python -m softac.cli``, which runs the module itself next: importing it here too would
        # have runpy warn that it is already in sys.modules.)
        import softac.cli  # noqa: F401
except KeyboardInterrupt:
    # Ctrl-C while the command starts (torch takes seconds to import): an interrupted command's exit, no traceback.
    # A program that imports softac gets its KeyboardInterrupt as usual.
    if not _as_command():
        raise
    import sys

    print("interrupted while softac was starting; nothing was run", file=sys.stderr)
    raise SystemExit(130) from None

from softac.version import __version__  # noqa: E402 (softac.__version__, defined in softac.version)
__all__ = ["SAC", "TD3", "DDPG", "PPO", "SARSA", "Agent", "load", "evaluate_policy",
           "Callback", "CallbackList", "EveryNSteps", "StopTrainingOnRewardThreshold",
           "Config", "ConfigError", "EnvConfig", "RunConfig", "SACConfig", "BufferConfig",
           "load_config", "train", "Results"]
