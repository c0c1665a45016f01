"""Image replay: each frame stored once, frame stacks rebuilt at sample time.

Storing ``obs`` and ``next_obs`` stacks of 4 frames costs 8 frames per transition. Here a frame
leaf (a ``[S, ...]`` stack, newest last, that slides by one frame per step) keeps only single
frames in a ring, and every stored frame points to the frame before it in its episode; an
episode's first frame points to itself, so a stack rebuilt near the start repeats it, exactly
as the env padded it. A transition keeps two frame indices: its observation's newest frame and
its next observation's newest frame (at a time limit that is the true final frame, written as an
extra frame). A stack of S is then S - 1 pointer hops back from the newest frame, and
``next_obs``'s stack shares S - 1 frames with ``obs``'s, so nothing crosses an episode boundary.

Frames per transition: 1 + 1/episode_length (plus a frame when an episode starts), and the frame
ring holds ``capacity * (1 + FRAME_SLACK)`` frames. When short episodes would need more, the
oldest transitions are dropped first, so the memory bound holds for any episode length.
Vector leaves (``state``) are stored per transition, as in :class:`ReplayBuffer`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from softac.buffers.replay import Batch, check_fits, leaf_bytes, torch_dtype

FRAME_SLACK = 0.04  # extra frame slots per transition: episode ends and starts
CHECKED_ADDS = 64   # adds whose stacks are checked to slide by one frame (a wrong frame-leaf declaration fails early)


class FrameReplayBuffer:
    """Replay of ``(s, a, r, s', terminated)`` with frame-stack leaves stored one frame per step."""

    def __init__(self, capacity: int, obs_space: gym.spaces.Dict, action_dim: int, gamma: float, batch_size: int,
                 device="cpu", seed: int = 0, frame_keys=("image",), n_envs: int = 1, sample_keys=None):
        self.capacity, self.gamma, self.batch_size = capacity, gamma, batch_size
        self.device = torch.device(device)
        self.frame_keys = tuple(frame_keys)
        missing = [k for k in self.frame_keys if k not in obs_space.spaces]
        if missing:
            raise ValueError(f"frame leaves {missing} are not observation leaves; valid: {', '.join(obs_space.spaces)}")
        stacks = {obs_space[k].shape[0] for k in self.frame_keys}
        if len(stacks) != 1 or len(obs_space[self.frame_keys[0]].shape) < 2:
            raise ValueError(f"frame leaves {self.frame_keys} must be [S, ...] stacks of one length S, "
                             f"got shapes {[obs_space[k].shape for k in self.frame_keys]}")
        self.stack = stacks.pop()
        self.vector_keys = tuple(k for k in obs_space.spaces if k not in self.frame_keys)
        # Transitions in ring order read frames that are at most this much out of write order (an env's
        # last S - 1 steps, each writing up to S + 1 frames for every env): dropping the oldest
        # transition while it is within this margin of the overwrite keeps every later one intact too.
        self._margin = (self.stack - 1) * n_envs * (self.stack + 1) + 1
        self.n_frames = int(capacity * (1 + FRAME_SLACK)) + self._margin + n_envs * (self.stack + 1)
        dev = self.device
        frame = leaf_bytes(obs_space, self.frame_keys) // self.stack
        per_slot = 2 * leaf_bytes(obs_space, self.vector_keys) + 3 * 8 + 4 * action_dim + 4 + 4
        check_fits(self.n_frames * (frame + 8 + 8) + capacity * per_slot, capacity, dev)
        self.frames = {k: torch.empty((self.n_frames, *obs_space[k].shape[1:]), dtype=torch_dtype(obs_space[k].dtype),
                                      device=dev) for k in self.frame_keys}
        self.prev = torch.zeros(self.n_frames, dtype=torch.long, device=dev)  # the frame before, in its episode
        self._frame_step = np.full(self.n_frames, -1, dtype=np.int64)      # when each slot was written (host)
        self.obs = {k: torch.empty((capacity, *obs_space[k].shape), dtype=torch_dtype(obs_space[k].dtype), device=dev)
                    for k in self.vector_keys}
        self.next_obs = {k: torch.empty_like(v) for k, v in self.obs.items()}
        self.obs_frame = torch.zeros(capacity, dtype=torch.long, device=dev)
        self.next_frame = torch.zeros(capacity, dtype=torch.long, device=dev)
        self._oldest_frame = np.zeros(capacity, dtype=np.int64)  # write count of the oldest frame a transition reads
        self.action = torch.empty((capacity, action_dim), dtype=torch.float32, device=dev)
        self.reward = torch.empty(capacity, dtype=torch.float32, device=dev)
        self.terminated = torch.empty(capacity, dtype=torch.float32, device=dev)
        self.start, self.size = 0, 0      # valid transitions: [start, start + size) mod capacity
        self.frames_written = 0           # total frames ever written (slot = count mod n_frames)
        self._adds = 0
        self._last: list[dict | None] = [None] * n_envs  # per env: its last next_obs stacks and their frame slots
        # Batches carry only the leaves the learner reads: a frame stack nobody reads (the images of the
        # state-only and DINO agents) would cost more to rebuild and convert than the rest of the batch.
        read = lambda k: sample_keys is None or k in sample_keys
        self._sampled_vectors = tuple(k for k in self.vector_keys if read(k))
        self._sampled_frames = tuple(k for k in self.frame_keys if read(k))
        self.generator = torch.Generator(device=dev).manual_seed(seed)
        self._out = self._alloc(batch_size)
        self._idx = torch.empty(batch_size, dtype=torch.long, device=dev)

    def __len__(self) -> int:
        return self.size

    @property
    def frames_per_transition(self) -> float:
        """Frame slots allocated per transition of capacity (the memory figure; 8 for naive obs + next_obs stacks)."""
        return self.n_frames / self.capacity

    def bytes_per_transition(self) -> float:
        total = sum(v.element_size() * v.numel() for v in self.frames.values())
        total += sum(2 * v.element_size() * v.numel() for v in self.obs.values())
        total += sum(v.element_size() * v.numel() for v in (self.prev, self.obs_frame, self.next_frame, self.action,
                                                             self.reward, self.terminated))
        return total / self.capacity

    def _empty_stacks(self, k: str, n: int) -> torch.Tensor:
        stack = torch.empty((n, self.stack, *self.frames[k].shape[1:]), dtype=self.frames[k].dtype, device=self.device)
        # Image stacks [B, S, H, W] are built channels_last (S innermost), the layout the CNN reads:
        # converting a gathered stack to float in place of layout is ~3x cheaper than with a transpose.
        return stack.contiguous(memory_format=torch.channels_last) if stack.dtype == torch.uint8 and \
            stack.dim() == 4 else stack

    def _alloc(self, n: int) -> Batch:
        def leaves():
            out = {k: torch.empty((n, *self.obs[k].shape[1:]), dtype=self.obs[k].dtype, device=self.device)
                   for k in self._sampled_vectors}
            for k in self._sampled_frames:
                out[k] = self._empty_stacks(k, n)
            return out

        return Batch(obs=leaves(), action=torch.empty((n, self.action.shape[1]), device=self.device),
                     reward=torch.empty(n, device=self.device), next_obs=leaves(), discount=torch.empty(n, device=self.device))

    # ------------------------------------------------------------------ writing
    def _write_frame(self, frames: dict, prev_slot: int | None) -> int:
        """Store one frame of every frame leaf; returns its slot. Transitions reading the slot's old frame go first."""
        count = self.frames_written
        while self.size and self._oldest_frame[self.start] <= count - self.n_frames + self._margin:
            self.start, self.size = (self.start + 1) % self.capacity, self.size - 1
        slot = count % self.n_frames
        for k, f in frames.items():
            self.frames[k][slot] = torch.as_tensor(f, device=self.device)
        self.prev[slot] = slot if prev_slot is None else prev_slot
        self._frame_step[slot] = count
        self.frames_written += 1
        return slot

    def _write_stack(self, stacks: dict) -> list[int]:
        """A stack that does not continue the env's last one (an episode start): its distinct frames, chained."""
        first = {k: v[0] for k, v in stacks.items()}
        # The reset padding (copies of the first frame) is rebuilt by the self-pointer: write it once.
        j = 1
        while j < self.stack and all(np.array_equal(stacks[k][j], first[k]) for k in stacks):
            j += 1
        slots = [self._write_frame(first, None)] * j
        for i in range(j, self.stack):
            slots.append(self._write_frame({k: v[i] for k, v in stacks.items()}, slots[-1]))
        return slots  # slots[i] holds stack position i

    def add(self, obs: dict, action, reward, next_obs: dict, terminated) -> None:
        """Add ``n`` transitions (leading axis = env index), as :meth:`ReplayBuffer.add`."""
        action = np.asarray(action, dtype=np.float32)
        reward = np.asarray(reward, dtype=np.float32)
        terminated = np.asarray(terminated, dtype=np.float32)
        for i in range(len(reward)):
            s = {k: np.asarray(obs[k][i]) for k in self.frame_keys}
            s2 = {k: np.asarray(next_obs[k][i]) for k in self.frame_keys}
            if self._adds < CHECKED_ADDS:
                for k in self.frame_keys:
                    if not np.array_equal(s2[k][:-1], s[k][1:]):
                        raise ValueError(f"leaf {k!r} is not a frame stack that slides by one frame per step "
                                         f"(newest last); declare only such leaves in the env's frame_stacks")
            last = self._last[i]
            if last is not None and all(np.array_equal(s[k], last["stacks"][k]) for k in self.frame_keys):
                slots = last["slots"]  # continues the episode: its frames are stored already
            else:
                slots = self._write_stack(s)
            if any(self._frame_step[x] < self.frames_written - self.n_frames for x in slots):
                slots = self._write_stack(s)  # frames of a long-idle env were overwritten meanwhile
            new = self._write_frame({k: v[-1] for k, v in s2.items()}, slots[-1])
            # The transition slot: a full ring drops its oldest transition.
            if self.size == self.capacity:
                self.start, self.size = (self.start + 1) % self.capacity, self.size - 1
            t = (self.start + self.size) % self.capacity
            self.obs_frame[t], self.next_frame[t] = slots[-1], new
            self._oldest_frame[t] = self._frame_step[slots[0]]
            for k in self.vector_keys:
                self.obs[k][t] = torch.as_tensor(np.asarray(obs[k][i]), device=self.device)
                self.next_obs[k][t] = torch.as_tensor(np.asarray(next_obs[k][i]), device=self.device)
            self.action[t] = torch.as_tensor(action[i], device=self.device)
            self.reward[t] = float(reward[i])
            self.terminated[t] = float(terminated[i])
            self.size += 1
            self._last[i] = {"stacks": {k: v.copy() for k, v in s2.items()}, "slots": slots[1:] + [new]}
            self._adds += 1

    # ------------------------------------------------------------------ sampling
    def sample(self, batch_size: int | None = None) -> Batch:
        """Uniform sample with replacement; stacks rebuilt by following ``prev`` from the newest frames."""
        n = self.batch_size if batch_size is None else batch_size
        # Offsets from the oldest valid transition, drawn into the preallocated index when the size is the usual one.
        idx = torch.randint(0, self.size, (n,), generator=self.generator, device=self.device,
                            out=self._idx if n == self.batch_size else None)
        return self.gather(idx.add_(self.start).remainder_(self.capacity), self._out if n == self.batch_size else None)

    def index(self, i) -> torch.Tensor:
        """Storage indices of the i-th oldest stored transitions (0 = oldest)."""
        return (torch.as_tensor(i, device=self.device) + self.start) % self.capacity

    def gather(self, idx: torch.Tensor, out: Batch | None = None) -> Batch:
        """The transitions at storage indices ``idx``, stacks rebuilt."""
        out = self._alloc(len(idx)) if out is None else out
        for k in self._sampled_vectors:
            torch.index_select(self.obs[k], 0, idx, out=out.obs[k])
            torch.index_select(self.next_obs[k], 0, idx, out=out.next_obs[k])
        # slots[j]: the frame j steps before the observation's newest one; s' = s shifted by the next frame.
        slot = self.obs_frame[idx]
        nxt = self.next_frame[idx]
        S = self.stack
        sampled = {k: self.frames[k] for k in self._sampled_frames}
        for j in range(S):
            for k, frames in sampled.items():
                f = frames[slot]
                out.obs[k][:, S - 1 - j] = f
                if j < S - 1:
                    out.next_obs[k][:, S - 2 - j] = f
            if j < S - 1:
                slot = self.prev[slot]
        for k, frames in sampled.items():
            out.next_obs[k][:, S - 1] = frames[nxt]
        torch.index_select(self.action, 0, idx, out=out.action)
        torch.index_select(self.reward, 0, idx, out=out.reward)
        torch.index_select(self.terminated, 0, idx, out=out.discount)
        out.discount.mul_(-self.gamma).add_(self.gamma)  # gamma * (1 - terminated)
        return out

    def stacks(self, newest: torch.Tensor) -> dict[str, torch.Tensor]:
        """The sampled frame leaves' stacks ``[n, S, ...]`` whose newest frames are the frame slots ``newest``
        (``obs_frame[idx]``: the stacks of s of the transitions ``idx``; ``next_frame[idx]``: of s'), as
        :meth:`gather` builds them: how a sequence replay reads a window's stacks."""
        slot = newest
        out = {k: self._empty_stacks(k, len(newest)) for k in self._sampled_frames}
        for j in range(self.stack):
            for k, stack in out.items():
                stack[:, self.stack - 1 - j] = self.frames[k][slot]
            if j < self.stack - 1:
                slot = self.prev[slot]
        return out

    # ------------------------------------------------------------------ checkpoints
    def _filled(self) -> tuple[int, int]:
        """Frame slots and transition slots ever written: slots are written in order, so these are prefixes."""
        return min(self.frames_written, self.n_frames), min(self._adds, self.capacity)

    def state_dict(self) -> dict:
        # Only the written prefix: until the rings wrap, the rest of the allocation (most of it, early in a
        # run) is uninitialised memory that no transition reads.
        nf, nt = self._filled()
        frame_part = lambda v: v[:nf].clone()
        part = lambda v: v[:nt].clone()
        return {"n_frames": self.n_frames, "capacity": self.capacity,
                "frames": {k: frame_part(v) for k, v in self.frames.items()}, "prev": frame_part(self.prev),
                "frame_step": torch.as_tensor(self._frame_step[:nf].copy()),
                "obs": {k: part(v) for k, v in self.obs.items()}, "next_obs": {k: part(v) for k, v in self.next_obs.items()},
                "obs_frame": part(self.obs_frame), "next_frame": part(self.next_frame),
                "oldest_frame": torch.as_tensor(self._oldest_frame[:nt].copy()), "action": part(self.action),
                "reward": part(self.reward), "terminated": part(self.terminated),
                "start": self.start, "size": self.size, "frames_written": self.frames_written, "adds": self._adds,
                "generator": self.generator.get_state(),
                # Each env's open chain: a resumed run continues it as the uninterrupted one does (a fresh chain
                # would write S frames more, and drop other transitions than it).
                "last": [None if x is None else {"stacks": {k: torch.as_tensor(v) for k, v in x["stacks"].items()},
                                                 "slots": torch.as_tensor(x["slots"])} for x in self._last]}

    def load_state_dict(self, state: dict) -> None:
        # Checkpoints before the prefix format held the whole allocation and no sizes: the same load reads them.
        n_frames, capacity = state.get("n_frames", state["prev"].shape[0]), state.get("capacity", state["action"].shape[0])
        if n_frames != self.n_frames or capacity != self.capacity:
            raise ValueError(f"saved frame buffer has {capacity} transitions, capacity is {self.capacity}")
        nf, nt = state["prev"].shape[0], state["action"].shape[0]
        for k in self.frames:
            self.frames[k][:nf].copy_(state["frames"][k])
        for k in self.obs:
            self.obs[k][:nt].copy_(state["obs"][k])
            self.next_obs[k][:nt].copy_(state["next_obs"][k])
        self.prev[:nf].copy_(state["prev"])
        for name in ("obs_frame", "next_frame", "action", "reward", "terminated"):
            getattr(self, name)[:nt].copy_(state[name])
        self._frame_step[:] = -1
        self._frame_step[:nf] = state["frame_step"].numpy()
        self._oldest_frame[:nt] = state["oldest_frame"].numpy()
        self.start, self.size, self.frames_written = state["start"], state["size"], state["frames_written"]
        self._adds = state["adds"]
        last = state.get("last")  # older checkpoints: the next add of each env starts a fresh chain
        self._last = [None] * len(self._last) if last is None or len(last) != len(self._last) else [
            None if x is None else {"stacks": {k: v.numpy() for k, v in x["stacks"].items()},
                                    "slots": [int(i) for i in x["slots"]]} for x in last]
        self.generator.set_state(state["generator"])
