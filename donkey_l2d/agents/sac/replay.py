"""SAC's replay: a ring of preprocessed steps (numpy), filled one whole episode at a time.

Each slot holds one record of an episode: the 40x40 uint8 view, the measured speed, the
control history the policy saw (5 x [steering, speed action, speed]), the action taken, its
reward and ``done`` (terminal). Its next observation is the episode's next record, found
through ``next_idx``; a terminal record points at itself (its next state is never used).

The last record of a truncated episode (time limit) has no next observation in the
episode: we DROP that transition (it stays stored, as the next observation of the record
before it, but is never sampled). Bootstrapping from its own observation would teach the
critic that the state repeats, and it is 1 transition in 1000.

Overwriting is sequential, so a slot's ``next_idx`` always points into its own episode or,
for the newest episode's last record, at data that is never sampled from that slot.
"""

from __future__ import annotations

import numpy as np

from .networks import CONTROL, HISTORY, VIEW
from .policy import initial_history, next_history


def control_history(actions: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """(N, 15) float32: for record t the controls of records t-5 .. t-1, oldest first, each
    [steering, speed action, measured speed]; zeros before the first record. It replays the
    car policy's own state steps over the episode, so the two cannot drift apart."""
    out = np.empty((len(speeds), HISTORY * CONTROL), np.float32)
    history = initial_history()
    for t, (steering, speed_action) in enumerate(actions[:, :2]):
        out[t] = history.reshape(-1)
        history = next_history(history, steering, speed_action, speeds[t])
    return out


class Replay:
    def __init__(self, capacity: int, action_dim: int) -> None:
        self.capacity = capacity
        self.views = np.zeros((capacity, VIEW, VIEW), np.uint8)
        self.tails = np.zeros((capacity, 1 + HISTORY * CONTROL), np.float32)  #: speed + hist
        self.actions = np.zeros((capacity, action_dim), np.float32)
        self.rewards = np.zeros(capacity, np.float32)
        self.done = np.zeros(capacity, np.float32)
        self.next_idx = np.zeros(capacity, np.int64)
        self.valid = np.zeros(capacity, bool)
        self.ptr = 0
        self.steps = 0  #: records stored now (<= capacity)
        self._valid_idx = np.zeros(0, np.int64)

    @property
    def transitions(self) -> int:
        return len(self._valid_idx)

    def add(self, views: np.ndarray, speeds: np.ndarray, actions: np.ndarray,
            rewards: np.ndarray, terminal: np.ndarray, truncated: np.ndarray) -> None:
        n = len(rewards)
        if n == 0:
            return
        idx = (self.ptr + np.arange(n)) % self.capacity
        a = np.asarray(actions, np.float32)
        self.views[idx] = views
        self.tails[idx, 0] = speeds
        self.tails[idx, 1:] = control_history(a, np.asarray(speeds, np.float32))
        self.actions[idx] = a[:, : self.actions.shape[1]]
        self.rewards[idx] = rewards
        term = np.asarray(terminal, bool)
        self.done[idx] = term
        self.next_idx[idx] = np.append(idx[1:], idx[-1])
        valid = ~np.asarray(truncated, bool) | term
        valid[-1] = term[-1]  # an episode's last record has no next observation unless terminal
        self.valid[idx] = valid
        self.ptr = int((self.ptr + n) % self.capacity)
        self.steps = min(self.steps + n, self.capacity)
        self._valid_idx = np.flatnonzero(self.valid)

    def sample(self, rng: np.random.Generator, batch: int) -> tuple[np.ndarray, np.ndarray]:
        """(batch,) slot indices of transitions (with replacement) and of their next records."""
        idx = self._valid_idx[rng.integers(0, len(self._valid_idx), size=batch)]
        return idx, self.next_idx[idx]
