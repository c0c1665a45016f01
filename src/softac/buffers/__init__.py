"""Replay memories. :func:`make_replay` picks the one a task needs from its spec and plain settings."""

from __future__ import annotations

from softac.buffers.replay import Batch, ReplayBuffer


def make_replay(spec, capacity: int, gamma: float, batch_size: int, device="cpu", seed: int = 0, n_envs: int = 1,
                her_strategy: str = "none", her_k: int = 4, sample_keys=None, sequences=None):
    """The replay for a task (``spec``: its :class:`~softac.envs.spec.EnvSpec`).

    A task that declares frame-stack leaves gets the replay that stores each frame once; ``her_strategy``
    other than ``none`` the hindsight replay over the task's goal contract; anything else the plain ring.
    ``sample_keys``: the leaves the learner reads (None: all), the only ones the frame replay's batches hold.
    ``sequences``: a recurrent learner's :class:`~softac.buffers.sequence.SequenceSettings`: the sequence replay,
    whose batches are ``batch_size`` windows (frame-stack leaves stored once each there too).
    """
    from softac.config import ConfigError

    space = spec.observation_space
    if sequences is not None:
        from softac.buffers.sequence import SequenceReplay

        if her_strategy != "none":
            raise ConfigError(f"buffer.her_strategy={her_strategy}: hindsight relabelling of windows for a recurrent "
                              f"learner is not supported (a relabelled goal would change the history the memory "
                              f"read); use buffer.her_strategy=none or algo.memory=none")
        return SequenceReplay(capacity, space, spec.action_dim, gamma, batch_size, sequences, n_envs, device, seed,
                              spec.frame_stacks, sample_keys)
    if her_strategy != "none":
        from softac.buffers.her import HindsightReplayBuffer
        from softac.envs.goal import check_goal_leaves

        check_goal_leaves(space)
        if spec.goal is None:
            raise ConfigError(f"buffer.her_strategy: {spec.id} has no goal_spec() nor compute_reward, so its rewards "
                              f"cannot be recomputed for new goals; use buffer.her_strategy=none")
        if spec.frame_stacks:
            raise ConfigError(f"buffer.her_strategy: hindsight replay of frame-stack leaves "
                              f"({', '.join(spec.frame_stacks)}) is not supported; use buffer.her_strategy=none")
        return HindsightReplayBuffer(capacity, space, spec.action_dim, gamma, batch_size, spec.goal, her_strategy,
                                     her_k, n_envs, device, seed=seed)
    if spec.frame_stacks:
        from softac.buffers.frames import FrameReplayBuffer

        return FrameReplayBuffer(capacity, space, spec.action_dim, gamma, batch_size, device, seed, spec.frame_stacks,
                                 n_envs=n_envs, sample_keys=sample_keys)
    return ReplayBuffer(capacity, space, spec.action_dim, gamma, batch_size, device, seed=seed)


__all__ = ["Batch", "ReplayBuffer", "make_replay"]
