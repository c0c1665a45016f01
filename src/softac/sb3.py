"""Stable-Baselines3's constructor, ``learn`` and ``evaluate_policy`` names, mapped onto softac's config keys.

``softac.SAC(env, learning_rate=1e-3, buffer_size=50_000, ent_coef="auto_0.1", policy_kwargs=dict(net_arch=[64, 64]))``
becomes the config keys those names mean (``algo.lr_actor``, ``algo.lr_critic``, ``algo.lr_alpha``,
``buffer.capacity``, ``algo.learn_alpha`` with ``algo.alpha``, ``algo.hidden_sizes``), so ``config.yaml`` shows
softac's keys, and ``softac train RUN/config.yaml`` trains the same run. A name whose meaning softac does not have is
a one-line :class:`~softac.config.ConfigError` saying what to use instead. The signatures followed are SB3 2.x's
(``SAC.__init__``, ``TD3.__init__``, ``PPO.__init__``, ``BaseAlgorithm.learn``, ``evaluate_policy``).
"""

from __future__ import annotations

import math

from softac.config import ConfigError
from softac.learners import LEARNERS
from softac.schedules import lr_factor

SB3_POLICIES = ("MlpPolicy", "CnnPolicy", "MultiInputPolicy")

# SB3's activation_fn classes by name -> algo.activation
ACTIVATIONS = {"ReLU": "relu", "Tanh": "tanh", "ELU": "elu", "GELU": "gelu", "SiLU": "silu"}

# SB3 names that mean nothing softac can do the same way, with what to use instead.
NO_EQUIVALENT = {
    "use_sde": "softac has no state-dependent exploration; SAC explores with its squashed Gaussian, TD3 with "
               "exploration='gaussian' or 'ou' and exploration_sigma",
    "sde_sample_freq": "softac has no state-dependent exploration (use_sde)",
    "use_sde_at_warmup": "softac has no state-dependent exploration (use_sde); before learning_starts it acts "
                         "uniformly at random",
    "optimize_memory_usage": "softac's replay keeps each observation leaf once in its own dtype (uint8 frames "
                             "stay uint8, each frame once); there is nothing to switch on",
    "n_steps": "softac's SAC and TD3 use one-step targets",
    "stats_window_size": "softac logs every episode to RUN/episodes.csv and a train.csv row every "
                         "run.log_every env steps: set run={'log_every': N}",
    "replay_buffer_kwargs": "give replay_buffer_class=HerReplayBuffer with it, or buffer={'capacity': N}",
    "rollout_buffer_class": "PPO's rollout is softac's own (algo.n_steps x env.n_envs steps)",
    "rollout_buffer_kwargs": "PPO's rollout is softac's own (algo.n_steps x env.n_envs steps)",
    "target_kl": "softac's PPO has no KL early stop; algo.clip_range bounds the update",
    "_init_setup_model": "softac builds the learner at the first need (learn, predict, save)",
}


def _ratio(x, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise ConfigError(f"{what}: expected a number, got {x!r}")
    return float(x)


def learning_rate(value, keys: tuple[str, ...]) -> list[tuple[str, object]]:
    """SB3's ``learning_rate``: a float, or a schedule ``f(progress_remaining)`` (1 at the start, 0 at the end).

    A schedule becomes ``algo.lr_schedule`` (``linear`` or ``cosine``) from ``f(1)`` down to ``algo.lr_floor =
    f(0) / f(1)``; softac's schedules move with ``env step / run.total_steps`` as SB3's with ``progress_remaining``,
    so ``get_linear_fn(3e-4, 0, 1)`` is ``lr_schedule: linear`` with ``lr_floor: 0``. Any other shape is refused."""
    if not callable(value):
        return [(k, _ratio(value, "learning_rate")) for k in keys]
    points = [i / 8 for i in range(9)]  # progress p = 1 - progress_remaining
    try:
        rates = [float(value(1.0 - p)) for p in points]
    except Exception as e:  # noqa: BLE001 - the user's function: say it failed, in one line
        raise ConfigError(f"learning_rate: the schedule raised {type(e).__name__}: {e}") from None
    start = rates[0]
    if not start > 0 or not all(math.isfinite(r) for r in rates):
        raise ConfigError(f"learning_rate: the schedule gives {start!r} at the start (progress_remaining=1); "
                          f"expected a positive rate")
    floor = rates[-1] / start
    for kind in ("constant", "linear", "cosine"):
        if kind == "constant" and floor != 1.0:
            continue
        if 0.0 <= floor <= 1.0 and all(math.isclose(r, start * lr_factor(kind, floor, p), rel_tol=1e-4,
                                                    abs_tol=1e-12 * start) for r, p in zip(rates, points)):
            out = [(k, start) for k in keys]
            return out + ([] if kind == "constant" else [("algo.lr_schedule", kind), ("algo.lr_floor", floor)])
    raise ConfigError(f"learning_rate: this schedule ({', '.join(f'{r:.3g}' for r in rates[::4])} at "
                      f"progress_remaining 1, 0.5, 0) is not one softac has: algo.lr_schedule is linear or cosine "
                      f"from the rate to algo.lr_floor times it over run.total_steps, or constant")


def ent_coef(value) -> list[tuple[str, object]]:
    """SAC's ``ent_coef``: ``"auto"`` (a learned alpha from 1.0, as SB3 starts it), ``"auto_0.1"`` (learned from
    0.1) or a number (fixed alpha, SAC v1)."""
    if isinstance(value, str):
        if value == "auto":
            return [("algo.learn_alpha", True), ("algo.alpha", 1.0)]
        if value.startswith("auto_"):
            try:
                start = float(value[5:])
            except ValueError:
                start = -1.0
            if start > 0:
                return [("algo.learn_alpha", True), ("algo.alpha", start)]
        raise ConfigError(f"ent_coef: {value!r} is not 'auto', 'auto_<start>' (e.g. 'auto_0.1') or a number")
    return [("algo.learn_alpha", False), ("algo.alpha", _ratio(value, "ent_coef"))]


def train_freq(freq, gradient_steps) -> list[tuple[str, object]]:
    """SB3's ``train_freq`` (``n`` or ``(n, "step")``) with its ``gradient_steps`` (per ``n`` steps; -1: ``n``).

    softac runs ``update_every * gradient_steps`` updates every ``update_every`` env steps, so SB3's ``g`` updates
    every ``n`` steps are ``algo.update_every = n`` with ``algo.gradient_steps = g / n``: ``g`` must be a multiple
    of ``n``."""
    if isinstance(freq, tuple):
        if len(freq) != 2 or freq[1] not in ("step", "episode"):
            raise ConfigError(f"train_freq: expected n or (n, 'step'), got {freq!r}")
        if freq[1] == "episode":
            raise ConfigError("train_freq: softac updates every algo.update_every env steps, not at episode ends; "
                              "give train_freq=n (steps)")
        freq = freq[0]
    if isinstance(freq, bool) or not isinstance(freq, int) or freq < 1:
        raise ConfigError(f"train_freq: a whole number of env steps >= 1, got {freq!r}")
    g = 1 if gradient_steps is None else gradient_steps
    if isinstance(g, bool) or not isinstance(g, int) or (g < 1 and g != -1):
        raise ConfigError(f"gradient_steps: a whole number >= 1 (or -1: as many as train_freq), got {g!r}")
    g = freq if g == -1 else g
    if g % freq:
        raise ConfigError(f"train_freq={freq} with gradient_steps={g}: softac runs algo.update_every x "
                          f"algo.gradient_steps updates every algo.update_every env steps, so its gradient steps per "
                          f"env step are {g}/{freq}; give gradient_steps a multiple of train_freq (e.g. "
                          f"gradient_steps={freq}, or -1)")
    return [("algo.update_every", freq), ("algo.gradient_steps", g // freq)]


def policy_kwargs(kwargs, learner: str) -> list[tuple[str, object]]:
    """SB3's ``policy_kwargs``: ``net_arch`` (one list, or ``dict(pi=..., qf=...)`` / ``dict(pi=..., vf=...)``
    with the same list), ``activation_fn``, ``n_critics`` (SAC, TD3), ``log_std_init`` (PPO)."""
    if not isinstance(kwargs, dict):
        raise ConfigError(f"policy_kwargs: expected a dict (e.g. dict(net_arch=[64, 64])), got {kwargs!r}")
    out: list[tuple[str, object]] = []
    for key, value in kwargs.items():
        if key == "net_arch":
            arch = value
            if isinstance(value, dict):
                lists = {tuple(v) for v in value.values()}
                if len(lists) != 1:
                    raise ConfigError(f"policy_kwargs.net_arch: {value!r}: softac's actor and critics share one "
                                      f"algo.hidden_sizes; give one list, e.g. net_arch=[256, 256]")
                arch = list(next(iter(lists)))
            out.append(("algo.hidden_sizes", tuple(arch)))
        elif key == "activation_fn":
            name = getattr(value, "__name__", str(value))
            if name not in ACTIVATIONS:
                raise ConfigError(f"policy_kwargs.activation_fn: {name} is not one softac has; valid: "
                                  f"{', '.join(f'torch.nn.{k}' for k in ACTIVATIONS)} (algo.activation)")
            out.append(("algo.activation", ACTIVATIONS[name]))
        elif key == "n_critics" and learner in ("sac", "td3"):
            out.append(("algo.n_critics", value))
        elif key == "log_std_init" and learner == "ppo":
            out.append(("algo.log_std_init", value))
        elif key == "share_features_extractor" and learner == "sac":
            out.append(("algo.share_encoder", bool(value)))
        else:
            raise ConfigError(f"policy_kwargs.{key}: softac has no such network setting; its own are net_arch, "
                              f"activation_fn, n_critics (SAC, TD3), log_std_init (PPO); `softac keys` lists every "
                              f"algo key (pass them by name, e.g. cnn_channels=(32, 64, 64))")
    return out


def her_buffer(cls, kwargs) -> list[tuple[str, object]]:
    """``replay_buffer_class=HerReplayBuffer`` with its ``replay_buffer_kwargs`` (``n_sampled_goal``,
    ``goal_selection_strategy``): softac's hindsight replay, ``buffer.her_strategy`` and ``buffer.her_k``."""
    if getattr(cls, "__name__", None) != "HerReplayBuffer":
        raise ConfigError(f"replay_buffer_class: softac's replay is its own; HerReplayBuffer becomes "
                          f"buffer.her_strategy (future, final, episode), other classes have no equivalent")
    kwargs = dict(kwargs or {})
    strategy = kwargs.pop("goal_selection_strategy", "future")
    strategy = getattr(strategy, "name", strategy)  # SB3's GoalSelectionStrategy enum or its name
    out = [("buffer.her_strategy", str(strategy).lower()), ("buffer.her_k", kwargs.pop("n_sampled_goal", 4))]
    kwargs.pop("copy_info_dict", None)
    if kwargs:
        raise ConfigError(f"replay_buffer_kwargs: {', '.join(kwargs)}: softac's hindsight replay takes "
                          f"n_sampled_goal (buffer.her_k) and goal_selection_strategy (buffer.her_strategy) only")
    return out


def device(value) -> str:
    """SB3's ``device``: ``"auto"`` is the first CUDA GPU where there is one, else the CPU."""
    import torch

    if isinstance(value, torch.device):
        return str(value)
    if value == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return value


def constructor_settings(learner: str, settings: dict) -> tuple[list[tuple[str, object]], dict]:
    """The SB3 names among an agent's keyword ``settings`` as ``(dotted key, value)`` overrides, and the settings
    left (softac's own names). Takes the SB3 names out of ``settings``."""
    settings = dict(settings)
    out: list[tuple[str, object]] = []
    pop = settings.pop
    if "learning_rate" in settings:
        out += learning_rate(pop("learning_rate"), LEARNERS[learner].learning_rates)
    if "buffer_size" in settings:
        out.append(("buffer.capacity", pop("buffer_size")))
    if "train_freq" in settings:
        out += train_freq(pop("train_freq"), pop("gradient_steps", None))
    elif settings.get("gradient_steps") == -1:
        pop("gradient_steps")  # as many as train_freq, which is 1
        out.append(("algo.gradient_steps", 1))
    if learner == "sac" and "ent_coef" in settings:
        out += ent_coef(pop("ent_coef"))
    if "target_entropy" in settings and settings["target_entropy"] == "auto":
        pop("target_entropy")
        out.append(("algo.target_entropy", None))  # -dim(A), SB3's "auto"
    if "policy_kwargs" in settings:
        out += policy_kwargs(pop("policy_kwargs") or {}, learner)
    if "tensorboard_log" in settings:
        root = pop("tensorboard_log")
        if root is not None:
            out.append(("run.out_dir", str(root)))  # each run's TensorBoard log is RUN/tb/ under it
    if "verbose" in settings:
        verbose = pop("verbose")
        if isinstance(verbose, bool) or not isinstance(verbose, int) or verbose < 0:
            raise ConfigError(f"verbose: 0, 1 or 2, got {verbose!r}")
        out.append(("run.progress", verbose >= 1))  # softac prints a progress bar, not SB3's log tables
    if "replay_buffer_class" in settings:
        cls = pop("replay_buffer_class")
        if cls is not None:
            out += her_buffer(cls, pop("replay_buffer_kwargs", None))
    if learner == "td3":
        if "target_policy_noise" in settings:
            out.append(("algo.target_noise", pop("target_policy_noise")))
        if "action_noise" in settings:
            noise = pop("action_noise")
            if noise is not None:
                raise ConfigError("action_noise: softac's TD3 and DDPG make their own exploration noise: "
                                  "exploration='gaussian' (or 'ou') with exploration_sigma=0.1 (in the policy's "
                                  "[-1, 1] actions)")
    if learner == "sac" and "target_update_interval" in settings:
        if pop("target_update_interval") != 1:
            raise ConfigError("target_update_interval: softac's SAC moves its targets at every update (algo.tau "
                              "sets how far)")
    if learner == "ppo" and callable(settings.get("clip_range")):
        raise ConfigError("clip_range: softac's PPO clip range is a number (algo.clip_range); schedules move "
                          "learning rates only (algo.lr_schedule)")
    if learner == "sac" and "action_noise" in settings and pop("action_noise") is not None:
        raise ConfigError("action_noise: SAC explores by sampling its squashed Gaussian; there is no added noise")
    for name, why in NO_EQUIVALENT.items():
        if name in settings and not (learner == "ppo" and name == "n_steps"):
            value = pop(name)
            if value not in (None, False, -1) and not (name == "n_steps" and value == 1) \
                    and not (name == "stats_window_size" and value == 100):
                raise ConfigError(f"{name}: no softac equivalent; {why}")
    return out, settings


def learn_settings(learner: str, log_interval, tb_log_name, reset_num_timesteps, steps_so_far: int) -> None:
    """Check SB3's ``learn`` arguments that softac does not need: ``log_interval`` at its default, ``tb_log_name``
    unset, ``reset_num_timesteps`` true only for the first call (a later call always goes on with the run)."""
    if log_interval is not None and log_interval != (1 if learner == "ppo" else 4):
        raise ConfigError(f"learn: log_interval={log_interval!r}: softac writes every episode to RUN/episodes.csv "
                          f"and a train.csv and TensorBoard row every run.log_every env steps; set "
                          f"run={{'log_every': N}} when making the agent")
    if tb_log_name is not None:
        raise ConfigError("learn: tb_log_name: each run's TensorBoard log is RUN/tb/; name the run with run_dir=... "
                          "(or run={'name': ...})")
    if reset_num_timesteps is True and steps_so_far > 0:
        raise ConfigError(f"learn: reset_num_timesteps=True: this agent has trained {steps_so_far} steps and a "
                          f"later learn goes on with the same run and step count (SB3's reset_num_timesteps=False); "
                          f"for a fresh run make a new agent")


# SB3's callbacks and the softac setting or class that does their work.
CALLBACKS = {"EvalCallback": "every run evaluates every run.eval_every env steps over run.eval_episodes episodes "
                             "and keeps the best policy in RUN/best.pt: run={'eval_every': N, 'eval_episodes': M}",
             "CheckpointCallback": "every run writes RUN/checkpoint.pt every run.checkpoint_every env steps: "
                                   "run={'checkpoint_every': N}",
             "StopTrainingOnRewardThreshold": "softac.StopTrainingOnRewardThreshold(threshold)",
             "ProgressBarCallback": "progress_bar=True",
             "CallbackList": "a list of softac.Callback"}


def check_callbacks(callbacks) -> None:
    """An SB3 callback (or SB3's plain ``f(locals, globals)``) handed to ``learn`` is refused in one line naming
    what does its work in softac; softac's callbacks subclass :class:`softac.callbacks.Callback`."""
    from softac.callbacks import Callback

    for cb in callbacks if isinstance(callbacks, (list, tuple)) else [callbacks]:
        if cb is None or isinstance(cb, Callback):
            continue
        name = type(cb).__name__
        if hasattr(cb, "init_callback") or name in CALLBACKS:
            instead = CALLBACKS.get(name, "a softac.Callback subclass with on_step(trainer) and the other events")
            raise ConfigError(f"learn: {name} is an SB3 callback, which softac's loop does not call; instead: "
                              f"{instead}")
        raise ConfigError(f"learn: callback {cb!r} is not a softac.Callback; subclass softac.Callback and override "
                          f"its events (on_step(trainer), on_eval(trainer, results), ...), or wrap a function in "
                          f"softac.EveryNSteps(n, fn)")
