"""Typed configs: frozen dataclasses are the one schema; YAML in, YAML out; ``key=value`` overrides.

Every field carries a docstring (the string literal under it): that is the documentation,
printed by ``softac keys``. Values are checked against their type, their ``Literal`` choices
and their range when the config is built, and a bad one stops with one line (:class:`ConfigError`).
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import inspect
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

import yaml

EXPERIMENTS_DIR = Path(__file__).resolve().parents[2] / "experiments"


class ConfigError(ValueError):
    """A config problem, worded as one line for the user (key, what was wrong, what is valid)."""


def bounded(default, lo=None, hi=None, *, lo_open=False):
    """A field with a numeric range, checked at build time (``lo_open``: ``lo`` itself is invalid)."""
    return field(default=default, metadata={"lo": lo, "hi": hi, "lo_open": lo_open})


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class ParkingConfig:
    walls: bool = True
    """Walls around the parking lot (highway-env's default); report 002 trains without them."""
    parked_vehicles: int = bounded(0, 0, 26)
    """Parked vehicles placed on random free spots (obstacles the ego car can crash into)."""
    episode_steps: int = bounded(100, 1)
    """Time limit in policy steps (report 002 uses 200)."""
    reward_weights: tuple[float, ...] = (1.0, 0.3, 0.0, 0.0, 0.02, 0.02)
    """Weights of the goal distance over (x, y, vx, vy, cos h, sin h): r = -(sum_i w_i |achieved_i - desired_i|)^p."""
    reward_p: float = bounded(0.5, 0.0, lo_open=True)
    """The exponent p of the weighted goal distance."""
    success_goal_reward: float = bounded(0.12, 0.0, lo_open=True)
    """Success (and termination) when the goal reward is above minus this."""
    collision_reward: float = -5.0
    """Reward added at a step where the ego car is crashed."""
    fast_simulation: bool = True
    """Skip highway-env's closest-lane search after every simulation step, whose result parking never reads:
    the episodes are identical and a step ~3x cheaper (0.65 -> 0.2 ms here). false: highway-env's own step."""


@dataclass(frozen=True)
class EnvConfig:
    id: str = "Pendulum-v1"
    """Gymnasium id (any registered env, including softac's own tasks)."""
    max_episode_steps: Optional[int] = bounded(None, 1)
    """Time limit in env steps; null keeps the env's own limit."""
    n_envs: int = bounded(1, 1)
    """Envs stepped in parallel by the collector (async processes when > 1)."""
    step_beside_update: bool = False
    """Off-policy learners: step the envs in their own process(es) while the learner's update runs, so
    an env step costs only its round trip (the update then samples the replay without the step in
    flight). Pays off only where an env step costs well over the ~0.3 ms round trip (BENCHMARKS.md)."""
    refined_reward: bool = False
    """Report 003's refined reward (BipedalWalker): a fall gives -10, every other reward is x10."""
    terrain: Literal["random", "fixed"] = "random"
    """BipedalWalker terrain (report 003): a new random terrain each episode, or one fixed terrain."""
    terrain_seed: int = 0
    """The seed k of the fixed terrain when ``terrain: fixed``."""
    kwargs: dict = field(default_factory=dict)
    """Extra keyword arguments passed to ``gymnasium.make`` (e.g. ``{hardcore: true}``)."""
    parking: ParkingConfig = field(default_factory=ParkingConfig)
    """highway-env parking options (``env.id: parking-v0``, report 002)."""


@dataclass(frozen=True)
class SACConfig:
    name: Literal["sac"] = "sac"
    """The learner."""
    gamma: float = bounded(0.99, 0.0, 1.0)
    """Discount factor gamma."""
    tau: float = bounded(0.005, 0.0, 1.0, lo_open=True)
    """Polyak coefficient: target <- (1 - tau) target + tau online (report 001's polyak p = 1 - tau)."""
    lr_actor: float = bounded(3e-4, 0.0, lo_open=True)
    """Adam learning rate of the actor."""
    lr_critic: float = bounded(3e-4, 0.0, lo_open=True)
    """Adam learning rate of the critics."""
    lr_alpha: float = bounded(3e-4, 0.0, lo_open=True)
    """Adam learning rate of log(alpha) when alpha is learned."""
    batch_size: int = bounded(256, 1)
    """Transitions per gradient step."""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layer widths of actor and critics."""
    activation: Literal["relu", "tanh", "elu", "gelu", "silu"] = "relu"
    """Hidden activation."""
    n_critics: int = bounded(2, 1)
    """Critics in the ensemble (report 001 uses 2)."""
    aggregation: Literal["min", "mean", "median"] = "min"
    """How the target (and the actor's Q) aggregates the critics (report 001 compares the three)."""
    alpha: float = bounded(0.2, 0.0)
    """Temperature: fixed value (SAC v1) or initial value when learned (SAC v2)."""
    learn_alpha: bool = True
    """Learn alpha toward ``target_entropy`` (SAC v2) instead of keeping it fixed (SAC v1)."""
    target_entropy: Optional[float] = None
    """Target entropy H-bar for the learned alpha; null means -dim(A)."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this before the Bellman target."""
    actor_update: Literal["after_critic", "simultaneous"] = "after_critic"
    """after_critic: the actor's loss reads the critics after their step (SB3, CleanRL). simultaneous: every
    loss at the same parameters, then every step, as in the original SAC code; one stacked critic pass,
    a slightly faster update (BENCHMARKS.md has its 3-seed BipedalWalker check)."""
    log_std_min: float = -20.0
    """Lower clamp of the actor's log sigma."""
    log_std_max: float = 2.0
    """Upper clamp of the actor's log sigma."""
    learning_starts: int = bounded(5000, 0)
    """Uniform random actions, and no updates, until this many env steps."""
    update_every: int = bounded(1, 1)
    """Run the updates every K env steps (K * gradient_steps updates each time)."""
    gradient_steps: int = bounded(1, 1)
    """Gradient steps per env step."""
    actor_keys: Optional[tuple[str, ...]] = None
    """Observation leaves the actor reads; null means all leaves."""
    critic_keys: Optional[tuple[str, ...]] = None
    """Observation leaves the critics read; null means all leaves (asymmetric SAC: add privileged ones)."""
    share_encoder: bool = True
    """Actor and critics read an image (or ViT-feature) leaf through one encoder, trained by the critic loss
    (report 000 §3.3); off gives each network its own encoder."""
    actor_encoder_grad: bool = False
    """With a shared encoder, the actor loss trains it too; off, the actor reads its features detached."""
    cnn_channels: tuple[int, ...] = (32, 64, 64)
    """Widths of the CNN's three convolutions (8x8/4, 4x4/2, 3x3/1) over uint8 frame stacks."""
    encoder_features: int = bounded(256, 1)
    """Output width of each image leaf's encoder (the CNN, or the trainable head over frozen ViT tokens)."""
    frames_centred: bool = False
    """The CNN reads frames as x - 0.5 (DrQ, SAC-AE) instead of x in [0, 1], so its first-layer filters see inputs of
    both signs (on [0, 1] frames most of them died early in training); the pixel presets turn it on, off keeps older
    runs' behaviour. Only the CNN reads it, so a learner that reads no image frame stack is refused."""
    image_shift: int = bounded(0, 0, 16)
    """DrQ's random shift: each sampled frame stack (of s and of s', drawn apart) moved by up to this many pixels
    each way, edges repeated, before the encoders read it (DrQ uses 4 for 84-pixel frames); 0 is off."""
    precision: Literal["auto", "bf16", "fp32-fused", "fp32"] = "auto"
    """The update's fast path or the reference: ``bf16`` (fused MLP kernels, bfloat16 matmuls on AMX/AVX-512-BF16,
    fp32 master weights, gradients and losses), ``fp32-fused`` (the same kernels in float32: the fastest choice
    on CPUs without bfloat16 units), ``fp32`` (plain autograd modules in float32, the reference path);
    ``auto`` is bf16 where the device has native bfloat16 matmuls, else fp32-fused."""
    compile: Literal["auto", "on", "off"] = "auto"
    """Compile the hand-written update (state-vector tasks on the fused path) with torch.compile: Inductor turns
    the small ops around the matmuls into a few C++ kernels, ~1.5x faster on this CPU, after a one-off compile of
    ~15 s (cached on disk). ``auto``: compiled when the run makes at least 10k updates; ``on`` always (it needs a
    C++ compiler); ``off``: eager."""


@dataclass(frozen=True)
class BufferConfig:
    capacity: int = bounded(1_000_000, 1)
    """Replay capacity in transitions (FIFO ring, preallocated)."""
    save_with_checkpoint: bool = False
    """Also write the replay buffer into the checkpoint (needed for an exact --resume). Without it a resumed run
    first refills the empty buffer with ``learning_starts`` steps of its current policy, then updates again."""
    her_strategy: Literal["none", "future", "final", "episode"] = "none"
    """Hindsight experience replay on goal envs: where relabelled goals come from in the transition's episode
    (later steps, the last step, any step); ``none`` replays the original goals only."""
    her_k: int = bounded(4, 1)
    """HER goals sampled per real goal: a fraction k / (k + 1) of each batch is relabelled."""


@dataclass(frozen=True)
class RunConfig:
    total_steps: int = bounded(100_000, 1)
    """Env steps to train for."""
    seed: int = 0
    """Seeds torch, numpy and the envs (in one place: softac.envs.make.seed_everything)."""
    eval_every: int = bounded(10_000, 1)
    """Evaluate the deterministic policy every N env steps."""
    eval_episodes: int = bounded(10, 1)
    """Episodes per evaluation."""
    checkpoint_every: int = bounded(50_000, 1)
    """Write a checkpoint every N env steps (and at the end)."""
    log_every: int = bounded(1000, 1)
    """Write training metrics every N env steps."""
    out_dir: str = "runs"
    """Parent folder of run directories (runs/<env>__<algo>__<seed>__<time>)."""
    name: Optional[str] = None
    """Run directory name under out_dir; null makes <env>__<algo>__<seed>__<time>."""
    device: str = "cpu"
    """Torch device of the networks and the replay buffer."""
    threads: int = bounded(0, 0)
    """Torch intra-op threads; 0 keeps torch's default."""
    flush_denormal: bool = True
    """Flush denormal floats (below ~1.2e-38) to zero on the CPU, for the whole process: Adam's second
    moments of tiny gradients turn denormal and every op touching them gets slow (an update ~14 % slower
    in training here, BENCHMARKS.md). false: IEEE gradual underflow."""
    progress: bool = True
    """Show the progress bar."""
    video_every: int = bounded(0, 0)
    """Record one episode of the current policy every N training episodes (report 002 VII), and at the end one
    compilation of those clips labelled with the episode number (RUN/videos/); 0 records none."""


ALGO_CONFIGS: dict[str, type] = {"sac": SACConfig}


@dataclass(frozen=True)
class TD3Config:
    name: Literal["td3"] = "td3"
    """The learner: TD3 (Fujimoto et al. 2018); DDPG is the setting n_critics=1, policy_delay=1, target_noise=0."""
    gamma: float = bounded(0.99, 0.0, 1.0)
    """Discount factor gamma."""
    tau: float = bounded(0.005, 0.0, 1.0, lo_open=True)
    """Polyak coefficient of the actor and critic targets (report 001's polyak p = 1 - tau)."""
    lr_actor: float = bounded(1e-3, 0.0, lo_open=True)
    """Adam learning rate of the actor."""
    lr_critic: float = bounded(1e-3, 0.0, lo_open=True)
    """Adam learning rate of the critics."""
    batch_size: int = bounded(256, 1)
    """Transitions per gradient step."""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layer widths of actor and critics."""
    activation: Literal["relu", "tanh", "elu", "gelu", "silu"] = "relu"
    """Hidden activation."""
    n_critics: int = bounded(2, 1)
    """Critics (TD3: 2, twin critics with a min target; DDPG: 1)."""
    aggregation: Literal["min", "mean", "median"] = "min"
    """How the target aggregates the critics (TD3's clipped double Q is min)."""
    policy_delay: int = bounded(2, 1)
    """Actor and target updates once every d critic updates (TD3: 2; DDPG: 1)."""
    target_noise: float = bounded(0.2, 0.0)
    """Target policy smoothing: std of the Gaussian noise on the target action (TD3: 0.2; DDPG: 0)."""
    target_noise_clip: float = bounded(0.5, 0.0)
    """Target policy smoothing: the noise is clipped to [-c, c]."""
    exploration: Literal["gaussian", "ou"] = "gaussian"
    """Exploration noise added to the actor's action while training: Gaussian or Ornstein-Uhlenbeck."""
    exploration_sigma: float = bounded(0.1, 0.0)
    """Std of the Gaussian exploration noise, or the OU diffusion sigma (actions are in [-1, 1])."""
    ou_theta: float = bounded(0.15, 0.0)
    """OU mean-reversion rate theta: dx = theta (mu - x) dt + sigma sqrt(dt) N(0, 1)."""
    ou_mu: float = 0.0
    """OU long-run mean mu."""
    ou_dt: float = bounded(1e-2, 0.0, lo_open=True)
    """OU time step dt (the noise state is reset to mu at each episode start)."""
    learning_starts: int = bounded(10000, 0)
    """Uniform random actions, and no updates, until this many env steps."""
    update_every: int = bounded(1, 1)
    """Run the updates every K env steps (K * gradient_steps updates each time)."""
    gradient_steps: int = bounded(1, 1)
    """Critic gradient steps per env step."""
    actor_keys: Optional[tuple[str, ...]] = None
    """Observation leaves the actor reads; null means all leaves."""
    critic_keys: Optional[tuple[str, ...]] = None
    """Observation leaves the critics read; null means all leaves."""
    precision: Literal["bf16", "fp32-fused", "fp32"] = "bf16"
    """Matmuls of the update as SAC's: fused MLP kernels in bf16 (fp32 masters, outputs and losses), fused in fp32,
    or plain fp32 autograd (the reference). Env-step actions always use the plain fp32 layers."""
    compile: Literal["auto", "on", "off"] = "auto"
    """As SAC's: compile the hand-written update (state-vector tasks on the fused path) with torch.compile.
    ``auto``: when the run makes at least 10k updates; ``on`` always (it needs a C++ compiler); ``off``: eager."""


@dataclass(frozen=True)
class PPOConfig:
    name: Literal["ppo"] = "ppo"
    """The learner: PPO with the clipped surrogate (Schulman et al. 2017); envs: env.n_envs through the vector API."""
    gamma: float = bounded(0.99, 0.0, 1.0)
    """Discount factor gamma."""
    gae_lambda: float = bounded(0.95, 0.0, 1.0)
    """GAE lambda (1: Monte-Carlo advantages, 0: one-step TD errors)."""
    lr: float = bounded(3e-4, 0.0, lo_open=True)
    """Adam learning rate of policy and value function (one optimizer, one combined loss)."""
    n_steps: int = bounded(2048, 1)
    """Env steps per env in each rollout (a rollout holds n_steps x env.n_envs transitions)."""
    batch_size: int = bounded(64, 1)
    """Transitions per minibatch."""
    n_epochs: int = bounded(10, 1)
    """Passes over each rollout."""
    clip_range: float = bounded(0.2, 0.0, lo_open=True)
    """epsilon of the clipped surrogate: the ratio is clipped to [1 - eps, 1 + eps]."""
    clip_range_vf: Optional[float] = bounded(None, 0.0, lo_open=True)
    """Value clipping: V is kept within this of its rollout value; null leaves the value loss unclipped."""
    ent_coef: float = bounded(0.0, 0.0)
    """Entropy bonus coefficient c2."""
    vf_coef: float = bounded(0.5, 0.0)
    """Value loss coefficient c1."""
    max_grad_norm: Optional[float] = bounded(0.5, 0.0, lo_open=True)
    """Gradients are clipped to this global norm; null disables clipping."""
    normalize_advantage: bool = True
    """Normalise advantages to zero mean, unit std within each minibatch."""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the policy and the value function (report 002: 512, 256)."""
    activation: Literal["relu", "tanh", "elu", "gelu", "silu"] = "tanh"
    """Hidden activation (tanh as in report 002)."""
    tanh_mean: bool = False
    """Squash the Gaussian mean with tanh (report 002's tanh-scaled output layer)."""
    log_std_init: float = 0.0
    """Initial log std of the state-independent Gaussian policy."""
    normalize_obs: bool = True
    """Running mean/std observation normalisation; the statistics are saved and used by the deployed actor."""
    normalize_reward: bool = True
    """Scale rewards by the running std of the discounted return (statistics saved with the checkpoint)."""
    clip_obs: float = bounded(10.0, 0.0, lo_open=True)
    """Normalised observations are clipped to [-c, c]."""
    clip_reward: float = bounded(10.0, 0.0, lo_open=True)
    """Normalised rewards are clipped to [-c, c]."""
    actor_keys: Optional[tuple[str, ...]] = None
    """Observation leaves the policy reads; null means all leaves."""
    critic_keys: Optional[tuple[str, ...]] = None
    """Observation leaves the value function reads; null means all leaves."""
    precision: Literal["fp32-fused", "bf16", "fp32"] = "fp32-fused"
    """Matmuls of the minibatch updates: fused MLP kernels in fp32 or bf16, or plain fp32 autograd; rollouts
    always use the plain fp32 layers (so the stored log-probs and the update's agree to rounding in fp32)."""
    compile: Literal["auto", "on", "off"] = "auto"
    """As SAC's: compile the hand-written minibatch step (state-vector tasks, fp32-fused) with torch.compile.
    ``auto``: when the run makes at least 50k minibatch steps; ``on`` always (it needs a C++ compiler); ``off``."""


@dataclass(frozen=True)
class SARSAConfig:
    name: Literal["sarsa"] = "sarsa"
    """The learner: linear semi-gradient SARSA on one-hot binned states (report 002's feature association)."""
    gamma: float = bounded(0.99, 0.0, 1.0)
    """Discount factor gamma."""
    lr: float = bounded(0.1, 0.0, lo_open=True)
    """Step size alpha of the semi-gradient update w <- w + alpha delta x."""
    bins: int = bounded(10, 2)
    """Bins per state dimension; the one-hot feature vector has bins^dims entries."""
    obs_low: Optional[tuple[float, ...]] = None
    """Lower edge of the bins per state dimension; null takes the observation space's bounds."""
    obs_high: Optional[tuple[float, ...]] = None
    """Upper edge of the bins per state dimension; null takes the observation space's bounds."""
    obs_keys: Optional[tuple[str, ...]] = None
    """Observation leaves that are discretised; null means all leaves."""
    action_bins: int = bounded(3, 2)
    """Discrete levels per action dimension, evenly spaced in [-1, 1]; the action set has action_bins^A members."""
    epsilon_start: float = bounded(1.0, 0.0, 1.0)
    """Exploration rate of the epsilon-greedy policy at the first step."""
    epsilon_end: float = bounded(0.05, 0.0, 1.0)
    """Exploration rate after the decay."""
    epsilon_decay_steps: int = bounded(50_000, 1)
    """Env steps over which epsilon decays linearly from epsilon_start to epsilon_end."""
    init_q: float = 0.0
    """Initial value of every weight (Q of unvisited states; optimistic values drive systematic exploration)."""
    max_memory_mb: float = bounded(1024.0, 0.0, lo_open=True)
    """Refuse settings whose weight table (bins^dims x actions x 4 bytes) would exceed this."""


ALGO_CONFIGS.update({"td3": TD3Config, "ppo": PPOConfig, "sarsa": SARSAConfig})


@dataclass(frozen=True)
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    """The task."""
    algo: Any = field(default_factory=SACConfig)
    """The learner and its hyper-parameters (``algo.name`` picks the learner)."""
    buffer: BufferConfig = field(default_factory=BufferConfig)
    """Replay memory."""
    run: RunConfig = field(default_factory=RunConfig)
    """Length, seed, evaluation, checkpoints, logging."""
    description: str = ""
    """One line saying what this experiment is."""
    compare: dict = field(default_factory=dict)
    """A comparison of several runs (learners: name -> preset, seeds, overrides, out_dir), run by
    ``softac compare`` or bench/report000_racing.py; a single run ignores it."""


# --------------------------------------------------------------------------- building
def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass, read from its source."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:] + [None]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(getattr(nxt, "value", None), ast.Constant):
            docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


def _describe(tp) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return " or ".join(_describe(a) for a in args) + " or null"
    if origin is tuple:
        return f"a list of {_describe(typing.get_args(tp)[0])}"
    return getattr(tp, "__name__", str(tp))


def _coerce(value, tp, key):
    """Check ``value`` against type ``tp``; return it converted (lists to tuples, ints to floats)."""
    origin = typing.get_origin(tp)
    bad = ConfigError(f"{key}: expected {_describe(tp)}, got {value!r}")
    if origin is typing.Union:
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key)
            except ConfigError:
                pass
        raise bad
    if origin is Literal:
        if isinstance(value, bool) and {"on", "off"} <= set(typing.get_args(tp)):
            value = "on" if value else "off"  # YAML 1.1 reads a bare on / off (and yes / no) as a bool
        if value not in typing.get_args(tp):
            close = difflib.get_close_matches(str(value), [str(a) for a in typing.get_args(tp)], 1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"{key}: {value!r} is not valid; expected {_describe(tp)}{hint}")
        return value
    if origin is tuple:
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
            raise bad
        (inner, *_) = typing.get_args(tp)
        return tuple(_coerce(v, inner, f"{key}[{i}]") for i, v in enumerate(value))
    if tp in (int, float) and isinstance(value, str):
        # YAML 1.1 reads 1e-3 (no dot) as a string; users mean a number.
        try:
            value = float(value)
        except ValueError:
            raise bad from None
    if tp is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise bad
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise bad
        return value
    if tp is dict:
        if not isinstance(value, dict):
            raise bad
        return dict(value)
    return value


def _unknown_key(key: str, valid) -> ConfigError:
    name = key.rsplit(".", 1)[-1]
    close = difflib.get_close_matches(name, list(valid), 1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return ConfigError(f"unknown key {key!r}: {hint}valid keys here: {', '.join(sorted(valid))}")


def _build(cls, data: dict, prefix: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'}: expected a mapping of keys, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in data:
        if k not in fields:
            raise _unknown_key(prefix + str(k), fields)
    kwargs = {}
    for name, f in fields.items():
        if name not in data:
            continue
        key = prefix + name
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            kwargs[name] = _build(tp, data[name], key + ".")
            continue
        if name == "algo" and cls is Config:
            kwargs[name] = build_algo(data[name])
            continue
        value = _coerce(data[name], tp, key)
        lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
        if value is not None and (lo is not None or hi is not None):
            lo_bad = lo is not None and (value <= lo if f.metadata.get("lo_open") else value < lo)
            if lo_bad or (hi is not None and value > hi):
                left = "(" if f.metadata.get("lo_open") else "["
                rng = f"{left}{'' if lo is None else lo}, {'inf' if hi is None else hi}]"
                raise ConfigError(f"{key}: {value!r} is out of range; valid: {rng}")
        kwargs[name] = value
    return cls(**kwargs)


def build_algo(data) -> Any:
    if isinstance(data, str):
        data = {"name": data}
    if not isinstance(data, dict):
        raise ConfigError(f"algo: expected a learner name or a mapping, got {data!r}")
    name = data.get("name", "sac")
    if name not in ALGO_CONFIGS:
        raise ConfigError(f"algo.name: unknown learner {name!r}; valid: {', '.join(sorted(ALGO_CONFIGS))}")
    return _build(ALGO_CONFIGS[name], data, "algo.")


def to_dict(obj) -> Any:
    """A config as plain YAML-able data (tuples become lists)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def from_dict(data: dict) -> Config:
    return _build(Config, data, "")


# --------------------------------------------------------------------------- presets, YAML, overrides
def preset_paths() -> dict[str, Path]:
    return {p.stem: p for p in sorted(EXPERIMENTS_DIR.glob("*.yaml"))}


def _read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark else ""
        raise ConfigError(f"{path}: not valid YAML{where}: {getattr(e, 'problem', e)}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k != "kwargs":
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def load_raw(name_or_path: str, _seen=()) -> dict:
    """The merged mapping of a preset name or YAML file, following ``extends: <preset>``."""
    path = Path(name_or_path)
    presets = preset_paths()
    if not (path.suffix in (".yaml", ".yml") and path.exists()):
        if name_or_path not in presets:
            close = difflib.get_close_matches(name_or_path, list(presets), 1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ConfigError(f"unknown preset or file {name_or_path!r}: {hint}run `softac presets` for the list")
        path = presets[name_or_path]
    data = _read_yaml(path)
    base = data.pop("extends", None)
    if base is not None:
        if base in _seen:
            raise ConfigError(f"{path}: 'extends' loops back to {base!r}")
        data = _merge(load_raw(str(base), _seen + (base,)), data)
    return data


def parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected key=value, e.g. algo.batch_size=512")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.strip().split("."), value


def apply_overrides(data: dict, overrides) -> dict:
    """Apply ``key=value`` strings (or ``(dotted_key, value)`` pairs) to a raw config mapping."""
    data = _merge({}, data)
    for item in overrides:
        (path, value), text = (parse_override(item), item) if isinstance(item, str) else ((item[0].split("."), item[1]), item[0])
        if path == ["algo"] and isinstance(value, str):
            # Switching learner keeps the preset's settings the new learner also has.
            new = ALGO_CONFIGS.get(value)
            old = data.get("algo", {}) if isinstance(data.get("algo"), dict) else {}
            keep = {f.name for f in dataclasses.fields(new)} if new else set()
            data["algo"] = {"name": value, **{k: v for k, v in old.items() if k in keep and k != "name"}}
            continue
        node = data
        for p in path[:-1]:
            if not isinstance(node.get(p, {}), dict):
                raise ConfigError(f"override {text!r}: {p!r} is not a section")
            node = node.setdefault(p, {})
        node[path[-1]] = value
    return data


def load_config(name_or_path: str, overrides: list[str] = ()) -> Config:
    """Build a :class:`Config` from a preset or YAML file plus ``key=value`` overrides."""
    return from_dict(apply_overrides(load_raw(name_or_path), list(overrides)))


def save_yaml(cfg: Config, path: Path) -> None:
    Path(path).write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))


def replace(cfg: Config, **changes) -> Config:
    """A copy of ``cfg`` with dotted keys changed and re-validated: ``replace(cfg, **{"run.seed": 1})``."""
    return from_dict(apply_overrides(to_dict(cfg), list(changes.items())))
