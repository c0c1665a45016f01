"""The config of a run: its sections assembled into :class:`Config`; presets; overrides; older keys.

The schema engine (building, checking, documenting, YAML) is :mod:`softac.schema`, re-exported here. Every field
carries a docstring (the string literal under it): that is the documentation, printed by ``softac keys``.
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional, Union

import yaml

# The env section is defined beside the envs, re-exported here (its old home), as are the task families' options
# (by their class names, below).
from softac.envs.options import EnvConfig, PomdpConfig  # noqa: F401
from softac.envs.tasks import FAMILIES
from softac.learners import ByName, learner_entry
from softac.schema import (  # noqa: F401 (the engine's public names, re-exported: softac.config is their old home)
    ConfigError, DuplicateKeyError, UniqueKeyLoader, add_rules, bounded, build, check_range, coerce, describe,
    field_docs, flatten, in_file, key_line, load_yaml, merge, own_default, parse_override, range_text, read_yaml,
    to_dict, unknown_key)

# The presets ship inside the package (a wheel has them too); the repository's experiments/ links here.
EXPERIMENTS_DIR = Path(__file__).resolve().parent / "presets"

# Episode seeds come in disjoint ranges, so no episode is both picked on and tested on: the evaluations during
# training (which pick best.pt) from SELECTION_SEED + run.seed, the final test (`softac eval`) from TEST_SEED.
SELECTION_SEED = 1_000_000
TEST_SEED = 10_000_000

# The sections of task options in EnvConfig, as the task families declare them: each applies to its family of envs
# only (softac.envs.tasks); set as null in a file, a section takes its defaults (to drop options the preset it
# extends sets).
TASK_OPTIONS: dict[str, type] = {f.section: f.options for f in FAMILIES}


def __getattr__(name: str):
    """A task family's options class by its name (``softac.config.RacingConfig``), as older code imports it."""
    options = next((f.options for f in FAMILIES if f.options.__name__ == name), None)
    if options is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return options


@dataclass(frozen=True)
class LearnerConfig:
    """What every learner has: its name and the discount."""

    name: str
    """The learner (``algo.name``)."""
    gamma: float = bounded(0.99, 0.0, 1.0)
    """Discount factor gamma."""


@dataclass(frozen=True)
class NeuralLearnerConfig(LearnerConfig):
    """The settings of every learner with networks (SAC, TD3, PPO), declared once: one type, range, docstring and
    default each. A learner that needs another default says so with ``own_default``."""

    batch_size: int = bounded(256, 1, 100_000_000)
    """Transitions per gradient step (PPO: per minibatch of the rollout); a run checks that one batch's
    activations fit the machine's memory before it builds the networks."""
    hidden_sizes: tuple[int, ...] = bounded((256, 256), 1, 1_000_000)
    """Hidden layer widths of the actor and the critics (PPO: of the policy and the value function; report 002's
    PPO uses 512, 256); an empty list makes them linear."""
    activation: Literal["relu", "tanh", "elu", "gelu", "silu"] = "relu"
    """Hidden activation (report 002's PPO uses tanh)."""
    actor_keys: Optional[tuple[str, ...]] = None
    """Observation leaves the actor (PPO: the policy) reads; null means all leaves."""
    critic_keys: Optional[tuple[str, ...]] = None
    """Observation leaves the critics (PPO: the value function) read; null means all leaves (asymmetric SAC: add
    privileged ones)."""
    cnn_channels: tuple[int, ...] = bounded((32, 64, 64), 1)
    """Widths of the CNN's three convolutions (8x8/4, 4x4/2, 3x3/1) over uint8 frame stacks."""
    encoder_features: int = bounded(256, 1)
    """Output width of each image leaf's encoder (the CNN, or the trainable head over frozen ViT tokens)."""
    frames_centred: bool = False
    """The CNN reads frames as x - 0.5 (DrQ, SAC-AE) instead of x in [0, 1], so its first-layer filters see inputs of
    both signs (on [0, 1] frames most of them died early in training); the pixel presets turn it on, off keeps older
    runs' behaviour. Only the CNN reads it, so a learner that reads no image frame stack is refused."""
    precision: Literal["auto", "bf16", "fp32-fused", "fp32"] = "auto"
    """The update's matmuls: ``bf16`` (fused MLP kernels in bfloat16 on AMX/AVX-512-BF16, fp32 master weights,
    gradients and losses; SAC runs its CNNs' convolutions in bf16 too), ``fp32-fused`` (the same kernels in float32:
    the fastest choice on CPUs without bfloat16 units), ``fp32`` (plain autograd modules in float32, the reference
    path). ``auto`` resolves per learner, in one place (softac.fast.resolve_precision): SAC and TD3 take bf16 where
    the CPU has native bfloat16 matmuls, else fp32-fused; PPO takes fp32-fused, because its rollout computes the
    stored log-probs in fp32 and the update's must agree with them. Env-step actions always use the plain fp32
    layers."""
    compile: Literal["auto", "on", "off"] = "auto"
    """Compile the hand-written update (state-vector tasks on the fused path; PPO's on fp32-fused) with
    torch.compile: Inductor turns the small ops around the matmuls into a few C++ kernels, ~1.5x faster on this CPU,
    after a one-off compile of ~15 s (cached on disk). ``auto``: compiled when the run makes enough updates to pay
    that back (SAC, TD3: 10k updates; PPO: 50k minibatch steps); ``on`` always (it needs a C++ compiler); ``off``:
    eager."""
    lr_schedule: Literal["constant", "linear", "cosine"] = "constant"
    """How every learning rate of the learner (each of its Adams': SAC's actor, critics and alpha, TD3's actor and
    critics, PPO's one) moves over the run, as RL Zoo's ``lin_`` schedules: from its setting at step 0 to
    ``lr_floor`` times it at ``run.total_steps``, in a straight line (``linear``) or a half cosine (``cosine``);
    ``constant`` keeps it (softac.schedules has the formulas). A function of the env step, so a resumed run continues
    it exactly. Lengthening a run on resume (a larger ``run.total_steps``) puts it on the longer run's schedule from
    the resumed step on: the rate there jumps up to that schedule's value (progress is step / the new total). The
    training log then has the rates."""
    lr_floor: float = bounded(0.0, 0.0, 1.0)
    """The learning rates at the end of a ``linear`` or ``cosine`` ``lr_schedule``, as a fraction of their setting
    (RL Zoo's linear schedules end at 0)."""


@dataclass(frozen=True)
class OffPolicyConfig(NeuralLearnerConfig):
    """What the replay learners (SAC, TD3) share: critics with Polyak targets, two Adams, the update schedule."""

    tau: float = bounded(0.005, 0.0, 1.0, lo_open=True)
    """Polyak coefficient of the targets: target <- (1 - tau) target + tau online (report 001's polyak p = 1 - tau)."""
    lr_actor: float = bounded(3e-4, 0.0, lo_open=True)
    """Adam learning rate of the actor."""
    lr_critic: float = bounded(3e-4, 0.0, lo_open=True)
    """Adam learning rate of the critics."""
    n_critics: int = bounded(2, 1, 100)
    """Critics in the ensemble (report 001 uses 2; TD3's twin critics are 2, DDPG has 1)."""
    aggregation: Literal["min", "mean", "median"] = "min"
    """How the target (and SAC's actor loss) aggregates the critics (report 001 compares the three; TD3's clipped
    double Q is min)."""
    learning_starts: int = bounded(5000, 0)
    """Uniform random actions, and no updates, until this many env steps."""
    update_every: int = bounded(1, 1)
    """Run the updates every K env steps (K * gradient_steps updates each time)."""
    gradient_steps: int = bounded(1, 1)
    """Gradient steps per env step (TD3: critic steps; its actor steps once every policy_delay of them)."""
    exploration_schedule: Literal["constant", "linear", "cosine"] = "constant"
    """How the learner's exploration setting moves over the run, from its setting at step 0 to ``exploration_end`` at
    ``run.total_steps`` (the shapes of ``lr_schedule``): SAC's target entropy H-bar (from ``target_entropy``, with
    the learned alpha), TD3's and DDPG's exploration noise sigma (from ``exploration_sigma``). ``constant``: none."""
    exploration_end: Optional[float] = None
    """The exploration setting at the end of the run when ``exploration_schedule`` is not constant: SAC's target
    entropy in nats (e.g. -2 dim(A) for a policy twice as narrow), TD3's noise sigma (>= 0); null: no schedule."""


@dataclass(frozen=True)
class SACConfig(OffPolicyConfig):
    name: Literal["sac"] = "sac"
    """The learner."""
    lr_alpha: float = bounded(3e-4, 0.0, lo_open=True)
    """Adam learning rate of log(alpha) when alpha is learned."""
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
    """Lower clamp of the actor's log sigma (below log_std_max)."""
    log_std_max: float = 2.0
    """Upper clamp of the actor's log sigma."""
    share_encoder: bool = True
    """Actor and critics read an image (or ViT-feature) leaf through one encoder, trained by the critic loss
    (report 000 §3.3); off gives each network its own encoder."""
    actor_encoder_grad: bool = False
    """With a shared encoder, the actor loss trains it too; off, the actor reads its features detached."""
    state_prediction: float = bounded(0.0, 0.0)
    """Asymmetric agents: weight of an auxiliary loss in which the shared encoder's image features (those the actor
    reads) predict, through a linear decoder, the vector leaves the critics read and the actor does not (the
    privileged state). The critics' loss alone trains that encoder to carry only what the state leaves do not; with
    this term its features also carry the state (speed, heading) the image-only actor has to infer. Trained with
    the critics' optimiser; 0 is off."""
    observation_critic: float = bounded(0.0, 0.0)
    """Asymmetric agents: weight of the TD loss of a second critic ensemble that reads only the actor's leaves (the
    observation) through the critics' shared image encoder, with gradients, and is trained with the critics (its
    own Polyak target, the same soft target from the actor's a'). The privileged critics can value a state from its
    state leaves, so their loss need not make that encoder carry what the image-only actor must read (the heading,
    the edge of the track); this critic's loss trains it as the symmetric agent's is trained. The actor still
    maximises the privileged critics' Q; 0 is off."""
    image_shift: int = bounded(0, 0, 16)
    """DrQ's random shift: each sampled frame stack (of s and of s', drawn apart) moved by up to this many pixels
    each way, edges repeated, before the encoders read it (DrQ uses 4 for 84-pixel frames); 0 is off. With a
    ``memory``, one offset per sampled window: its stacks move alike, so the memory sees no motion the env did not
    make."""
    critic: Literal["expected", "quantile"] = "expected"
    """``expected``: each critic is one Q(s, a), the target aggregates them (``aggregation``). ``quantile``: TQC
    (Kuznetsov et al. 2020): each critic outputs ``n_quantiles`` quantiles of the return, the target pools the N x M
    quantiles of the target critics at (s', a'), drops the largest ``top_quantiles_to_drop`` x N, and every online
    quantile regresses on every kept atom (quantile Huber loss, kappa 1); the actor maximises the mean of all."""
    n_quantiles: int = bounded(25, 1)
    """TQC: quantiles M per critic (the paper's and sb3-contrib's 25); only with ``critic: quantile``."""
    top_quantiles_to_drop: int = bounded(2, 0)
    """TQC: the largest quantiles dropped per critic from the pooled target, d (the paper's and RL Zoo's 2 of 25 with
    N = 2 drops 4 of 50 atoms); below ``n_quantiles``; only with ``critic: quantile``."""
    critic_layer_norm: bool = False
    """LayerNorm (per critic, with its own gain and bias) after each hidden Linear of the critics, before the
    activation, as DroQ's critics place it (Hiraoka et al. 2022); it keeps Q's scale in check at high replay
    ratios. The actor has none. The critics then take the autograd update (the fused kernels have no layer norm)."""
    reset_every: int = bounded(0, 0)
    """Periodic resets (Nikishin et al. 2022; D'Oro et al. 2023, with ``gradient_steps`` > 1 the replay-ratio
    scaling): every this many env steps the nets in ``reset`` go back to the weights the learner was built with
    (those ``run.seed`` derives, so a resumed run restores the same), their optimiser state is cleared and the
    target critics copy the reset critics; alpha and the replay are kept. The reset comes after that step's
    evaluation and checkpoint, never after the last step. 0: never."""
    reset: tuple[Literal["actor", "critic"], ...] = ("actor", "critic")
    """The nets ``reset_every`` resets (a shared image encoder belongs to the critics: it is reset with them)."""
    crossq: bool = False
    """CrossQ (Bhatt, Palenicek et al. 2024): batch renormalisation in the critics (of their input and of each hidden
    layer's activations, per critic) and no target critics. Q(s, a) and Q(s', a') are one pass over the stacked
    batch, so the normalisation sees the mixture of both, and y reads that pass with the gradient stopped; ``tau``
    is unused. The actor's loss reads the critics in eval mode (running statistics). With ``critic: quantile`` the
    critics are TQC's. It runs through the single-source SAC step (compiled for long runs, ``algo.compile``), the
    critics' matmuls in ``algo.precision``'s dtype and their normalisation in fp32; the paper and sb3-contrib pair it
    with ``policy_delay: 3`` and ``adam_beta1: 0.5``."""
    batch_renorm_momentum: float = bounded(0.01, 0.0, 1.0, lo_open=True)
    """CrossQ: how far each update moves the running mean and variance toward the batch's (sb3-contrib's 0.01)."""
    batch_renorm_warmup: int = bounded(100_000, 0)
    """CrossQ: critic updates of plain batch normalisation before batch renormalisation's corrections toward the
    running statistics start (r clipped to [1/3, 3], d to [-5, 5]; sb3-contrib's 100k)."""
    policy_delay: int = bounded(1, 1)
    """The actor and alpha take a step once every this many critic steps (CrossQ's 3; SAC's 1)."""
    adam_beta1: float = bounded(0.9, 0.0, 0.999)
    """beta1 of every Adam of the learner (actor, critics, alpha): Adam's 0.9; CrossQ uses 0.5."""
    # Recurrent SAC (Ni, Eysenbach & Salakhutdinov 2022): the recurrence lives in the nets and the batch.
    memory: Literal["none", "lstm", "gru"] = "none"
    """A recurrent layer between each network's encoder and its head, so the policy and the critics read the history
    of the episode, not one observation (partially observed tasks, ``env.pomdp``). With a memory the replay samples
    windows of ``burn_in + sequence_length`` steps of one episode and ``batch_size`` counts windows, not transitions;
    the update is the autograd one. ``none``: the feed-forward nets."""
    memory_hidden: int = bounded(128, 1)
    """Width of the LSTM's or GRU's state; each head reads it beside the current observation's features."""
    memory_inputs: tuple[Literal["obs", "action", "reward"], ...] = ("obs", "action")
    """What the recurrent layer reads at each step: the encoded observation leaves, the previous action, the previous
    reward (zero at an episode's first step). Ni et al. read all three; the reward makes the deployed actor need the
    reward at every step."""
    memory_shared: bool = False
    """One recurrent layer (the critics', trained by the critic loss) that the actor reads detached, instead of a
    separate one per network (Ni et al.'s finding: separate ones are more stable)."""
    sequence_length: int = bounded(64, 1)
    """Steps L of each sampled window that carry loss (Ni et al. use 64, or whole episodes)."""
    burn_in: int = bounded(0, 0)
    """Steps B before each window that only build the recurrent state, without loss or gradient (R2D2)."""
    memory_start: Literal["zero", "stored"] = "zero"
    """The recurrent state a window starts from: ``zero``, or the state the collecting actor and critics had at
    that step (``stored``, R2D2; kept in the replay and stale by the updates since; it costs 4 bytes per state
    number per transition: 2 KB for separate LSTMs of 128, 2 GB for a replay of 1M)."""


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
    her_k: int = bounded(4, 1, 100)
    """HER goals sampled per real goal: a fraction k / (k + 1) of each batch is relabelled."""


@dataclass(frozen=True)
class RunConfig:
    total_steps: int = bounded(100_000, 1, 10_000_000_000)
    """Env steps to train for (at most 10 billion: a run must end)."""
    seed: int = bounded(0, 0)
    """Seeds torch, numpy and the envs (in one place: softac.envs.make.seed_everything). The training envs' episodes
    start from seeds run.seed, run.seed + 1, ...; the evaluations during training from 1,000,000 + run.seed (see
    ``eval_episodes``)."""
    eval_every: int = bounded(10_000, 1)
    """Evaluate the deterministic policy every N env steps; each evaluation that beats the best so far writes
    RUN/best.pt (the policy alone, with its step and figures; ``softac eval/video/export RUN --best``)."""
    eval_episodes: int = bounded(10, 1, 100_000)
    """Episodes per evaluation, seeded 1,000,000 + run.seed + k (k < eval_episodes), the same at every evaluation.
    These evaluations pick best.pt, so their seeds stay below 10,000,000, where the seeds of the final test
    (``softac eval``: 10,000,000 + k) begin: run.seed + eval_episodes <= 9,000,000, so the best is never picked on
    its own test."""
    checkpoint_every: int = bounded(50_000, 1)
    """Write a checkpoint every N env steps (and at the end)."""
    log_every: int = bounded(1000, 1)
    """Write training metrics every N env steps."""
    out_dir: str = "runs"
    """Parent folder of run directories (runs/<env>__<algo>__<seed>__<time>)."""
    name: Optional[str] = None
    """Run directory name under out_dir (one folder name: no '/', not '.' or '..'); null makes
    <env>__<algo>__<seed>__<time>."""
    device: str = "cpu"
    """Torch device of the networks and the replay buffer."""
    threads: Union[int, Literal["auto"]] = bounded("auto", 0, 4096)
    """Torch intra-op threads. ``auto``: chosen when the run starts from the cores this process may use, how busy
    other processes keep them at that moment and the size of the update (softac.threads: a small MLP update gets
    one thread, one over images or 1024 wide the idle cores); the run's header prints the choice and its
    config.yaml records the number, which a resumed run keeps. N: N threads. 0: torch's default, one per core
    (what configs written before ``auto`` say)."""
    flush_denormal: bool = True
    """Flush denormal floats (below ~1.2e-38) to zero on the CPU, for the whole process: Adam's second
    moments of tiny gradients turn denormal and every op touching them gets slow (an update ~14 % slower
    in training here, BENCHMARKS.md). false: IEEE gradual underflow."""
    progress: bool = True
    """Show the progress bar."""
    video_every: int = bounded(0, 0)
    """Record one episode of the current policy every N training episodes (report 002 VII), and at the end one
    compilation of those clips labelled with the episode number (RUN/videos/); 0 records none."""
    resumed_from_snapshot: tuple[int, ...] = bounded((), 0)
    """The env steps at which this run was resumed from a portable snapshot (``softac train --resume FILE``): from
    each on it is not the uninterrupted run (its replay was refilled by the policy of then). Written by softac; a new
    run starts with none."""


@dataclass(frozen=True)
class TD3Config(OffPolicyConfig):
    name: Literal["td3"] = "td3"
    """The learner: TD3 (Fujimoto et al. 2018); DDPG is the setting n_critics=1, policy_delay=1, target_noise=0."""
    lr_actor: float = own_default(OffPolicyConfig, "lr_actor", 1e-3)
    lr_critic: float = own_default(OffPolicyConfig, "lr_critic", 1e-3)
    learning_starts: int = own_default(OffPolicyConfig, "learning_starts", 10000)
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


@dataclass(frozen=True)
class PPOConfig(NeuralLearnerConfig):
    name: Literal["ppo"] = "ppo"
    """The learner: PPO with the clipped surrogate (Schulman et al. 2017); envs: env.n_envs through the vector API."""
    batch_size: int = own_default(NeuralLearnerConfig, "batch_size", 64)
    hidden_sizes: tuple[int, ...] = own_default(NeuralLearnerConfig, "hidden_sizes", (64, 64))
    activation: Literal["relu", "tanh", "elu", "gelu", "silu"] = own_default(NeuralLearnerConfig, "activation", "tanh")
    gae_lambda: float = bounded(0.95, 0.0, 1.0)
    """GAE lambda (1: Monte-Carlo advantages, 0: one-step TD errors)."""
    lr: float = bounded(3e-4, 0.0, lo_open=True)
    """Adam learning rate of policy and value function (one optimizer, one combined loss)."""
    n_steps: int = bounded(2048, 1)
    """Env steps per env in each rollout (a rollout holds n_steps x env.n_envs transitions)."""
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
    tanh_mean: bool = False
    """Squash the Gaussian mean with tanh (report 002's tanh-scaled output layer)."""
    log_std_init: float = 0.0
    """Initial log std of the state-independent Gaussian policy."""
    normalize_obs: bool = True
    """Running mean/std observation normalisation; the statistics are saved and used by the deployed actor."""
    normalize_reward: bool = True
    """Scale rewards by the running std of the discounted return (statistics saved with the checkpoint)."""
    clip_obs: float = bounded(10.0, 0.0, lo_open=True, inf_ok=True)
    """Normalised observations are clipped to [-c, c]; inf: not clipped."""
    clip_reward: float = bounded(10.0, 0.0, lo_open=True, inf_ok=True)
    """Normalised rewards are clipped to [-c, c]; inf: not clipped."""


# SARSA has a discount and no networks: it takes LearnerConfig alone, so that `softac keys` lists no batch, layer,
# precision or compile settings it would ignore, and switching a preset to `algo=sarsa` keeps none of them.
@dataclass(frozen=True)
class SARSAConfig(LearnerConfig):
    name: Literal["sarsa"] = "sarsa"
    """The learner: linear semi-gradient SARSA on one-hot binned states (report 002's feature association)."""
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


# algo.name -> its schema, read from the learner registry (softac.learners), whose entries name these classes.
ALGO_CONFIGS = ByName("schema_class")


@dataclass(frozen=True)
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    """The task."""
    algo: Any = field(default_factory=SACConfig, metadata={"build": lambda data: build_algo(data)})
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


# --------------------------------------------------------------------------- rules
# What one field's range cannot say (softac.schema.add_rules): (section, holds, what is valid); the message names
# keys as {p}key and values as {key}.
RULES = (
    (SACConfig, lambda c: c.memory == "none" or (len(c.memory_inputs) > 0
                                                  and len(set(c.memory_inputs)) == len(c.memory_inputs)),
     "{p}memory_inputs: {memory_inputs} is not valid; expected each of obs, action, reward at most once, at least one"),
    (SACConfig, lambda c: c.log_std_min < c.log_std_max,
     "{p}log_std_min = {log_std_min} is not below {p}log_std_max = {log_std_max}; valid: min < max (the actor's "
     "log sigma is clamped to [min, max])"),
    (SACConfig, lambda c: c.critic != "quantile" or c.aggregation == "min",
     "{p}aggregation={aggregation} does not apply to {p}critic=quantile: TQC's target drops the top quantiles of the "
     "pooled critics instead and its actor reads their mean; leave {p}aggregation at its default (min)"),
    (SACConfig, lambda c: c.critic == "quantile" or (c.n_quantiles, c.top_quantiles_to_drop) == (25, 2),
     "{p}n_quantiles={n_quantiles} / {p}top_quantiles_to_drop={top_quantiles_to_drop} apply to quantile critics "
     "only; set {p}critic=quantile (TQC) or leave them at 25 / 2"),
    (SACConfig, lambda c: c.top_quantiles_to_drop < c.n_quantiles,
     "{p}top_quantiles_to_drop={top_quantiles_to_drop} leaves no quantile of {p}n_quantiles={n_quantiles} in the "
     "target; valid: 0 <= top_quantiles_to_drop < n_quantiles"),
    (SACConfig, lambda c: not c.crossq or (c.memory == "none" and not c.observation_critic
                                           and not c.state_prediction and not c.critic_layer_norm),
     "{p}crossq=true works on feed-forward critics without layer norm or auxiliary losses; set {p}memory=none, "
     "{p}observation_critic=0, {p}state_prediction=0 and {p}critic_layer_norm=false, or {p}crossq=false"),
    (SACConfig, lambda c: c.crossq or (c.batch_renorm_momentum, c.batch_renorm_warmup) == (0.01, 100_000),
     "{p}batch_renorm_momentum / {p}batch_renorm_warmup apply to CrossQ's critics only; set {p}crossq=true or leave "
     "them at 0.01 / 100000"),
    (SACConfig, lambda c: not c.reset_every or bool(c.reset),
     "{p}reset_every={reset_every} resets no net: {p}reset is empty; name actor, critic or both, or set "
     "{p}reset_every=0"),
    (OffPolicyConfig, lambda c: (c.exploration_schedule == "constant") == (c.exploration_end is None),
     "{p}exploration_schedule={exploration_schedule} with {p}exploration_end={exploration_end}: a schedule needs "
     "the value it ends at, and an end value a schedule; set both (linear or cosine, and the end) or neither"),
    (SACConfig, lambda c: c.learn_alpha or c.exploration_schedule == "constant",
     "{p}exploration_schedule={exploration_schedule} moves the target entropy of a learned alpha, and "
     "{p}learn_alpha is false; set {p}learn_alpha=true or {p}exploration_schedule=constant"),
    (TD3Config, lambda c: c.exploration_end is None or c.exploration_end >= 0,
     "{p}exploration_end={exploration_end} is TD3's exploration noise sigma at the end of the run; valid: >= 0"),
    (RunConfig, lambda c: c.name is None or (c.name not in ("", ".", "..") and "/" not in c.name
                                             and "\0" not in c.name),
     "{p}name={name!r} is not one folder name: the run directory would not be a folder of {p}out_dir; give a name "
     "without '/' that is not '.' or '..' (or set {p}out_dir, or --run-dir)"),
    (RunConfig, lambda c: c.seed + c.eval_episodes <= TEST_SEED - SELECTION_SEED,
     "{p}seed={seed} with {p}eval_episodes={eval_episodes}: the evaluations' episode seeds (1,000,000 + seed + k) "
     "would reach 10,000,000, where the final test's (softac eval) begin; valid: seed + eval_episodes <= 9,000,000"),
    (NeuralLearnerConfig, lambda c: c.actor_keys is None or len(c.actor_keys) > 0,
     "{p}actor_keys: [] names no observation leaf for the actor to read; give at least one leaf, or null for all"),
    (NeuralLearnerConfig, lambda c: c.critic_keys is None or len(c.critic_keys) > 0,
     "{p}critic_keys: [] names no observation leaf for the critics to read; give at least one leaf, or null for "
     "all"),
    (NeuralLearnerConfig, lambda c: len(c.cnn_channels) == 3,
     "{p}cnn_channels: {cnn_channels} is not valid; expected 3 widths, one per convolution (8x8/4, 4x4/2, 3x3/1)"),
)
add_rules(RULES)


def build_algo(data) -> Any:
    """The ``algo`` section, of the learner's own schema (``algo.name``, default sac)."""
    if isinstance(data, str):
        data = {"name": data}
    if not isinstance(data, dict):
        raise ConfigError(f"algo: expected a learner name or a mapping, got {data!r}")
    return build(learner_entry(data.get("name", "sac")).schema_class, data, "algo.")


# Presets, YAML files, saved run configs and checkpoints of older versions name some env keys otherwise; they
# keep loading, moved into their sections when the config is built, as the task families declare them. Keys that
# moved out of the env section, -> their section:
MOVED_ENV_KEYS = {old: f.section for f in FAMILIES for old in f.older_keys}


def _kwargs_section(env_id) -> str | None:
    """The section of the env whose options were gymnasium.make keyword arguments (env.kwargs) in older versions
    and are a typed section now; None for any other env."""
    return next((f.section for f in FAMILIES if f.options_were_kwargs and isinstance(env_id, str) and f.covers(env_id)),
                None)


def _env_id(*configs) -> str:
    """The env id the first of ``configs`` (raw mappings) that names one names, else the default."""
    for data in configs:
        env = data.get("env") if isinstance(data, dict) else None
        if isinstance(env, dict) and isinstance(env.get("id"), str):
            return env["id"]
    return EnvConfig.id


def _moved_env(env: dict, env_id: str) -> tuple[dict, Optional[str]]:
    """A raw env section with the keys of older versions moved into their sections, and the section that took
    ``env.kwargs`` (None if none did). An older key and its new name set to different values is an error."""
    env = dict(env)
    moved = {(section, old): (f"env.{old}", env.pop(old)) for old, section in MOVED_ENV_KEYS.items() if old in env}
    took_kwargs = _kwargs_section(env_id)
    if took_kwargs and isinstance(env.get("kwargs"), dict) and env["kwargs"]:
        moved.update({(took_kwargs, k): (f"env.kwargs.{k}", v) for k, v in env.pop("kwargs").items()})
    else:
        took_kwargs = None
    for (section, name), (old, value) in moved.items():
        target = env.get(section, {})
        if not isinstance(target, dict):
            raise ConfigError(f"env.{section}: expected a mapping of keys, got {target!r}")
        if name in target and target[name] != value:
            raise ConfigError(f"{old} is the older name of env.{section}.{name}, and the config sets both, to "
                              f"{value!r} and {target[name]!r}: keep env.{section}.{name}")
        env[section] = {**target, name: value}
    return env, took_kwargs


def moved_keys(data: dict) -> dict:
    """A raw config with its env keys of older versions in their sections."""
    if not isinstance(data, dict) or not isinstance(data.get("env"), dict):
        return data
    env = _moved_env(data["env"], _env_id(data))[0]
    # A section set as null in a file (after what it extends is merged) takes its defaults.
    env.update({section: {} for section in TASK_OPTIONS if section in env and env[section] is None})
    return {**data, "env": env}


def _extend(base: dict, data: dict) -> dict:
    """A file's mapping over the one it ``extends``. Its older env keys are moved first, so they override the
    base's new ones as they overrode its old ones; its ``env.kwargs`` of the racing env replace the base's
    section as a whole, as kwargs did."""
    if not isinstance(data.get("env"), dict):
        return merge(base, data)
    env, took_kwargs = _moved_env(data["env"], _env_id(data, base))
    out = merge(base, {**data, "env": env})
    if took_kwargs:
        out["env"][took_kwargs] = env[took_kwargs]
    return out


def _moved_key(path: list, env_id) -> list:
    """The key an override of an older env key sets now (``env.terrain`` -> ``env.bipedal.terrain``)."""
    if len(path) == 2 and path[0] == "env" and path[1] in MOVED_ENV_KEYS:
        return ["env", MOVED_ENV_KEYS[path[1]], path[1]]
    if path[:2] == ["env", "kwargs"] and _kwargs_section(env_id):
        return ["env", _kwargs_section(env_id), *path[2:]]
    return path


def _moved_overrides(data: dict, overrides: list) -> list:
    """Overrides of older env keys, set on their new keys (``env.kwargs.size=40`` on the racing env sets
    ``env.racing.size``), so they override a preset's new keys as they did its old ones."""
    parsed = [parse_override(o) if isinstance(o, str) else (str(o[0]).split("."), o[1]) for o in overrides]
    ids = [value for path, value in parsed if path == ["env", "id"]]
    env_id = ids[-1] if ids else _env_id(data)
    out = []
    for item, (path, value) in zip(overrides, parsed):
        new = _moved_key(path, env_id)
        out.append(item if new == path else (".".join(new), value))
    return out


def from_dict(data: dict) -> Config:
    return build(Config, moved_keys(data), "")


# --------------------------------------------------------------------------- presets, YAML, overrides
def preset_paths() -> dict[str, Path]:
    """The packaged presets by name, read from the installed package wherever the command runs from."""
    return {p.stem: p for p in sorted(EXPERIMENTS_DIR.glob("*.yaml"), key=lambda p: p.stem)}



def load_raw(name_or_path: str, _seen: tuple[Path, ...] = (), _asked_by: Optional[Path] = None) -> dict:
    """The merged mapping of a preset name or YAML file, following its ``extends:``.

    A name (``pendulum``) is a packaged preset. A YAML path given to a command is read from the working
    directory; one in ``extends:`` (``base.yaml``, ``./base.yaml``, ``../common.yml``) from the folder of the
    file that names it, so a folder of configs means the same from wherever it is run, or wherever it is moved.
    """
    presets = preset_paths()
    is_file = Path(name_or_path).suffix in (".yaml", ".yml")
    path = _asked_by.parent / name_or_path if _asked_by is not None else Path(name_or_path)
    if not (is_file and path.exists()):  # a directory or unreadable file named .yaml: read_yaml says which
        if is_file or name_or_path not in presets:
            close = difflib.get_close_matches(Path(name_or_path).stem, list(presets), 1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            asker = f"{_asked_by}: extends: " if _asked_by is not None else ""
            looked = f" (no {path})" if is_file and _asked_by is not None else ""
            raise ConfigError(f"{asker}unknown preset or file {name_or_path!r}{looked}: {hint}"
                              f"run `softac presets` for the list")
        path = presets[name_or_path]
    here = path.resolve()
    if here in _seen:
        raise ConfigError(f"{_asked_by}: 'extends' loops back to {name_or_path!r}")
    data = read_yaml(path)
    base = data.pop("extends", None)
    if base is not None:
        if not isinstance(base, str) or not base:
            raise ConfigError(f"{path}: extends: expected a preset name or a YAML file, got {base!r}")
        data = _extend(load_raw(base, _seen + (here,), path), data)
    return moved_keys(data)



def apply_overrides(data: dict, overrides) -> dict:
    """Apply ``key=value`` strings (or ``(dotted_key, value)`` pairs) to a raw config mapping."""
    data = merge({}, data)
    for item in _moved_overrides(data, list(overrides)):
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
    """Build a :class:`Config` from a preset or YAML file plus ``key=value`` overrides. A setting of the file that
    does not build is said with the file and its line."""
    raw = load_raw(name_or_path)
    try:
        return from_dict(apply_overrides(raw, list(overrides)))
    except ConfigError as e:
        raise in_file(e, name_or_path, overrides) from None




def save_yaml(cfg: Config, path: Path) -> None:
    """Write ``cfg`` as YAML atomically: a kill mid-write leaves the previous file (``--resume`` reads it)."""
    from softac.store import atomic_write

    atomic_write(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))


def replace(cfg: Config, **changes) -> Config:
    """A copy of ``cfg`` with dotted keys changed and re-validated: ``replace(cfg, **{"run.seed": 1})``."""
    return from_dict(apply_overrides(to_dict(cfg), list(changes.items())))
