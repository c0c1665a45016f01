"""The task's frames for pretraining and probing: collected by a policy or read from a run's replay, cached as uint8.

A frame set is what the replay buffer keeps (:mod:`softac.buffers.frames`): single frames, each with a pointer to
the frame before it in its episode (an episode's first frame points to itself), so the agent's frame stacks are
rebuilt exactly as the env padded them, and the privileged ``state`` of the car at each frame (NaN where a replay
holds a frame without one). On disk: one ``.npz`` of ``frames`` uint8 ``[N, H, W]``, ``prev`` int64 ``[N]``,
``state`` float32 ``[N, K]`` and ``state_names``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softac.config import ConfigError, EnvConfig
from softac.store import atomic_write

IMAGE_KEY = "image"


@dataclass
class FrameSet:
    frames: np.ndarray        # uint8 [N, H, W]
    prev: np.ndarray          # int64 [N]: the frame before in its episode (itself at an episode's start)
    state: np.ndarray         # float32 [N, K]: the privileged state at each frame (NaN: unknown)
    state_names: tuple[str, ...]
    source: str = ""

    def __len__(self) -> int:
        return len(self.frames)

    def episodes(self) -> np.ndarray:
        """int64 ``[N]``: the episode of each frame, numbered in the order episodes begin."""
        ep = np.empty(len(self), np.int64)
        n = 0
        for i, p in enumerate(self.prev):
            if p == i:
                ep[i], n = n, n + 1
            else:
                ep[i] = ep[p]
        return ep

    def stacks(self, idx: np.ndarray, stack: int) -> np.ndarray:
        """uint8 ``[len(idx), stack, H, W]``: the frame stacks ending at frames ``idx``, newest last."""
        out = np.empty((len(idx), stack, *self.frames.shape[1:]), np.uint8)
        j = np.asarray(idx, np.int64)
        for s in range(stack - 1, -1, -1):
            out[:, s] = self.frames[j]
            j = self.prev[j]
        return out

    def last_episodes(self, n: int) -> "FrameSet":
        """The frames of the last ``n`` episodes to begin (all of them when there are fewer): of a run's replay, those
        of the policy as trained, not of its early exploration."""
        ep = self.episodes()
        keep = np.flatnonzero(ep > (int(ep.max()) if len(ep) else 0) - n)
        new_index = np.full(len(self), -1, np.int64)
        new_index[keep] = np.arange(len(keep))
        return FrameSet(self.frames[keep], new_index[self.prev[keep]], self.state[keep], self.state_names,
                        f"{self.source}, its last {n} episodes")

    def save(self, path: Path) -> None:
        def write(f):
            np.savez_compressed(f, frames=self.frames, prev=self.prev, state=self.state,
                                state_names=np.array(self.state_names, dtype=str), source=np.array(self.source))
        atomic_write(path, write)

    @classmethod
    def load(cls, path: str | Path) -> "FrameSet":
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                fs = cls(z["frames"], z["prev"].astype(np.int64), z["state"].astype(np.float32),
                         tuple(str(s) for s in z["state_names"]), str(z["source"]) if "source" in z else "")
        except FileNotFoundError:
            raise ConfigError(f"{path}: no such frames file") from None
        except (OSError, ValueError, KeyError) as e:
            raise ConfigError(f"{path} is not a frames file (.npz of frames, prev, state, state_names: "
                              f"{type(e).__name__})") from None
        n = len(fs.frames)
        if (fs.frames.dtype != np.uint8 or fs.frames.ndim != 3 or fs.prev.shape != (n,) or len(fs.state) != n
                or np.any(fs.prev < 0) or np.any(fs.prev > np.arange(n))):
            raise ConfigError(f"{path} is not a frames file: expected uint8 frames [N, H, W], prev [N] pointing at "
                              f"earlier frames and state [N, K]")
        return fs


def _scripted_action(state: np.ndarray, names: tuple[str, ...], target_speed: float, wander: float) -> np.ndarray:
    """(steer, gas, brake) in the env's [-1, 1] box: steer back to the centre line and along the track, plus the
    wandering term, and hold ``target_speed``. Steering right is positive; a positive heading error is the car
    turned left of the track (its angle counts counter-clockwise), a positive offset is right of the centre."""
    s = dict(zip(names, state))
    steer = np.clip(1.5 * s["heading_error"] - 0.6 * s["lateral_offset"] + wander, -1.0, 1.0)
    fast = s["speed"] > target_speed
    gas = 0.0 if fast else 0.5
    brake = 0.3 if s["speed"] > target_speed + 0.15 else 0.0
    # The wrapped env reads gas and brake from [-1, 1] (softac acts in [-1, 1]; RescaleAction maps to [0, 1]).
    return np.array([steer, 2 * gas - 1, 2 * brake - 1], np.float32)


def collect(env_cfg: EnvConfig, n: int, policy: str = "scripted", seed: int = 0, episode_steps: int = 250,
            progress: bool = False) -> FrameSet:
    """``n`` frames of the task's ``image`` leaf (the newest frame of each observation) with the car's state."""
    from softac.envs import make_env

    env = make_env(env_cfg)
    try:
        space = env.observation_space
        if IMAGE_KEY not in space.spaces:
            raise ConfigError(f"env.id: {env_cfg.id} has no {IMAGE_KEY!r} leaf of frames (its leaves: "
                              f"{', '.join(space.spaces)})")
        names = _state_names(env_cfg, space["state"].shape[0] if "state" in space.spaces else 0)
        if policy == "scripted" and not {"speed", "heading_error", "lateral_offset"} <= set(names):
            raise ConfigError(f"data.source: the scripted policy steers by the car state's speed, heading_error and "
                              f"lateral_offset, which {env_cfg.id} does not give; use data.source=random")
        frames = np.empty((n, *space[IMAGE_KEY].shape[1:]), np.uint8)
        prev = np.empty(n, np.int64)
        k = space["state"].shape[0] if "state" in space.spaces else 0
        state = np.full((n, k), np.nan, np.float32)
        rng = np.random.default_rng(seed)
        bar = _bar(n, "frames", progress)
        i, episode = 0, 0
        while i < n:
            obs, _ = env.reset(seed=seed * 100_003 + episode)
            episode += 1
            target, wander = rng.uniform(0.1, 0.6), 0.0
            for t in range(episode_steps):
                frames[i], prev[i] = obs[IMAGE_KEY][-1], i if t == 0 else i - 1
                if k:
                    state[i] = obs["state"]
                i += 1
                if i == n:
                    break
                if policy == "scripted":
                    # A slowly wandering steering offset (an AR(1) process): the car leaves the centre line, crosses
                    # the road and recovers, as an agent learning to drive does.
                    wander = 0.97 * wander + rng.normal(0.0, 0.08)
                    action = _scripted_action(obs["state"], names, target, wander)
                else:
                    action = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
                obs, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    break
            if bar:
                bar.update(bar.task_ids[0], completed=i)
        if bar:
            bar.stop()
    finally:
        env.close()
    return FrameSet(frames, prev, state, names, f"{policy} policy, seed {seed}")


def _state_names(env_cfg: EnvConfig, k: int) -> tuple[str, ...]:
    """The names of the ``k`` numbers of the ``state`` leaf: its task family's, else ``state[j]``."""
    from softac.envs.tasks import state_names

    return state_names(env_cfg, k)


def _bar(total: int, label: str, enabled: bool):
    if not enabled:
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn(f"[bold]{label}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    bar.start()
    bar.add_task(label, total=total)
    return bar


def from_replay(run: str | Path) -> FrameSet:
    """Every frame of a run's replay buffer (saved in its checkpoint), with the state of the transitions that
    observed it, in the order the frames were written."""
    import torch

    from softac.train.checkpoint import find_checkpoint, load_checkpoint

    path = find_checkpoint(run)
    state = load_checkpoint(path)
    buf = state.get("buffer")
    if not isinstance(buf, dict):
        raise ConfigError(f"data.replay: {path} holds no replay buffer; train the run with "
                          f"buffer.save_with_checkpoint=true (or collect frames: data.source=scripted)")
    from softac.config import from_dict as run_config

    cfg = run_config(state["config"])
    names = _state_names(cfg.env, buf["obs"]["state"].shape[-1] if "state" in buf.get("obs", {}) else 0)
    if "frames" in buf and IMAGE_KEY in buf["frames"]:
        frames = buf["frames"][IMAGE_KEY].numpy()
        step = buf["frame_step"].numpy()
        prev = buf["prev"].numpy().astype(np.int64)
        n_frames = len(frames)
        # A frame whose predecessor's slot was written over since (a wrapped ring) starts a chain here.
        alive = step >= 0
        prev = np.where(step[prev] <= step, prev, np.arange(n_frames))
        order = np.argsort(np.where(alive, step, np.iinfo(np.int64).max), kind="stable")[: int(alive.sum())]
        rank = np.full(n_frames, -1, np.int64)
        rank[order] = np.arange(len(order))
        new_prev = rank[prev[order]]
        new_prev = np.where(new_prev < 0, np.arange(len(order)), new_prev)
        k = buf["obs"]["state"].shape[-1] if "state" in buf["obs"] else 0
        states = np.full((len(order), k), np.nan, np.float32)
        if k:
            slots = buf["obs_frame"].numpy()
            valid = (buf["start"] + np.arange(buf["size"])) % max(len(slots), 1)
            valid = valid[valid < len(slots)]
            where = rank[slots[valid]]
            keep = where >= 0
            states[where[keep]] = buf["obs"]["state"][torch.as_tensor(valid[keep])].numpy()
        return FrameSet(frames[order], new_prev, states, names, f"replay of {path}")
    if IMAGE_KEY in buf.get("obs", {}):
        # A replay that stores whole stacks per transition: the newest frame of each, one episode each.
        obs = buf["obs"][IMAGE_KEY].numpy()
        idx = (buf["start"] + np.arange(buf["size"])) % len(obs)
        k = buf["obs"]["state"].shape[-1] if "state" in buf["obs"] else 0
        states = buf["obs"]["state"].numpy()[idx] if k else np.zeros((len(idx), 0), np.float32)
        return FrameSet(obs[idx, -1].copy(), np.arange(len(idx)), states.astype(np.float32), names,
                        f"replay of {path}")
    raise ConfigError(f"data.replay: the replay in {path} holds no {IMAGE_KEY!r} frames")


def load_or_collect(data, env_cfg: EnvConfig, cache: Path, progress: bool = False) -> FrameSet:
    """The frames of ``data`` (a :class:`~softac.pretrain.config.FramesConfig`): read from ``cache`` when it
    exists, else collected (or read from the replay) and written there."""
    if cache.exists():
        fs = FrameSet.load(cache)
    else:
        if data.source == "replay":
            fs = from_replay(data.replay)
        else:
            fs = collect(env_cfg, data.frames, data.source, data.seed, data.episode_steps, progress)
        fs.save(cache)
    from softac.envs.tasks import frame_size

    size, key = frame_size(env_cfg) or (None, None)
    if size is not None and fs.frames.shape[1:] != (size, size):
        raise ConfigError(f"{cache}: its frames are {fs.frames.shape[1]}x{fs.frames.shape[2]}, the task's are "
                          f"{size}x{size} ({key}); give another data.cache or the matching size")
    return fs


def split_episodes(fs: FrameSet, held_out: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Frame indices of the kept and the held-out episodes (a ``held_out`` fraction of them, at least one), so that
    no held-out frame is a near copy of a kept one."""
    ep = fs.episodes()
    n_ep = int(ep.max()) + 1 if len(ep) else 0
    if n_ep < 2:
        raise ConfigError(f"the frames hold {n_ep} episode(s); held-out frames need at least 2 episodes")
    out = np.random.default_rng(seed).permutation(n_ep)[: max(1, math.floor(held_out * n_ep))]
    test = np.isin(ep, out)
    return np.flatnonzero(~test), np.flatnonzero(test)
