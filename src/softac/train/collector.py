"""The collector: the only code that knows about autoreset, truncation and episode bookkeeping."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Transition:
    """One vector step as on-policy learners see it (``next_obs`` is the true final obs where an episode ended)."""

    obs: dict
    action: np.ndarray
    reward: np.ndarray
    next_obs: dict
    terminated: np.ndarray
    done: np.ndarray  # terminated | truncated: the episode ended here (a truncation still bootstraps)


@dataclass
class Episode:
    ret: float
    length: int
    success: bool | None
    reward_terms: dict[str, float] = field(default_factory=dict)
    """Each term's sum over the episode, for a task whose reward is a sum of named terms (:mod:`softac.envs.spec`)."""


def _episode_terms(final_info: dict, i: int) -> dict[str, float]:
    """Env ``i``'s per-episode reward-term sums from a vector env's ``final_info`` (empty where it reports none)."""
    sums = final_info.get("episode_reward_terms")
    if sums is None or not final_info.get("_episode_reward_terms", [True] * (i + 1))[i]:
        return {}
    return {k: float(v[i]) for k, v in sums.items() if not k.startswith("_")}


class Collector:
    """Steps a Gymnasium vector env (autoreset in the same step) and feeds the replay buffer.

    At an episode's end the vector env has already reset, so ``obs`` is the next episode's first
    observation; the transition is stored with the true final observation from ``info["final_obs"]``,
    and with ``terminated`` only (a time limit is a truncation, which keeps the bootstrap).
    """

    def __init__(self, envs, sink=None):
        self.envs, self.sink = envs, sink
        self.n = envs.num_envs
        self.obs: dict | None = None
        self.transition: Transition | None = None  # the last step, for learners that observe every step
        self.ep_return = np.zeros(self.n)
        self.ep_length = np.zeros(self.n, dtype=np.int64)

    def reset(self, seed: int) -> dict:
        self.obs, _ = self.envs.reset(seed=seed)
        self.ep_return[:] = 0
        self.ep_length[:] = 0
        return self.obs

    def step(self, action: np.ndarray) -> list[Episode]:
        self.step_async(action)
        return self.step_wait()

    def step_async(self, action: np.ndarray) -> None:
        """Send ``action``; async envs step it in their processes until :meth:`step_wait`."""
        self._action = action
        if hasattr(self.envs, "step_async"):
            self.envs.step_async(action)

    def step_wait(self) -> list[Episode]:
        """Finish the step sent by :meth:`step_async`: store the transition, return the episodes that ended."""
        action = self._action
        if hasattr(self.envs, "step_wait"):
            obs, reward, terminated, truncated, info = self.envs.step_wait()
        else:
            obs, reward, terminated, truncated, info = self.envs.step(action)
        done = terminated | truncated
        next_obs = obs
        if done.any():
            next_obs = {k: v.copy() for k, v in obs.items()}
            for i in np.flatnonzero(done):
                for k in next_obs:
                    next_obs[k][i] = info["final_obs"][i][k]
        if self.sink is not None:
            self.sink.add(self.obs, action, reward, next_obs, terminated)
            if done.any() and hasattr(self.sink, "end_episodes"):
                self.sink.end_episodes(done)  # hindsight replay needs episode bounds, truncations included
        self.transition = Transition(self.obs, action, reward, next_obs, terminated, done)
        self.ep_return += reward
        self.ep_length += 1
        finished = []
        for i in np.flatnonzero(done):
            final_info = info.get("final_info", {})
            success = final_info.get("is_success")
            success = bool(success[i]) if success is not None and final_info.get("_is_success", [True] * self.n)[i] else None
            finished.append(Episode(float(self.ep_return[i]), int(self.ep_length[i]), success,
                                    _episode_terms(final_info, i)))
            self.ep_return[i] = 0
            self.ep_length[i] = 0
        self.obs = obs
        return finished

    # -- checkpoints: the env state is rebuilt by replaying each env's current episode
    def state_dict(self) -> dict:
        return {"episodes": list(self.envs.call("episode_state")),
                "ep_return": self.ep_return.tolist(), "ep_length": self.ep_length.tolist()}

    def load_state_dict(self, state: dict) -> None:
        if hasattr(self.envs, "envs"):
            obs = [env.restore(s) for env, s in zip(self.envs.envs, state["episodes"])]
        else:
            self.envs.set_attr("_pending", state["episodes"])
            obs = list(self.envs.call("restore_pending"))
        self.obs = {k: np.stack([o[k] for o in obs]) for k in obs[0]}
        self.ep_return[:] = state["ep_return"]
        self.ep_length[:] = state["ep_length"]
