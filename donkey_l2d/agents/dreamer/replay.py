"""Dreamer's replay: one ring of records, episodes back to back, sampled as sequences.

Each slot is one record (observation t, the action taken on it, what it earned): the 40x40
uint8 view, the measured speed, the action, the previous action (zero at an episode's start),
the reward, ``cont`` = 1 - terminal, and ``first`` (the episode's first record). A sequence
may run across an episode boundary: the learner resets the model state at every ``first``
record, so no step of data is wasted on padding and short crash episodes are as usable as
long ones (DreamerV3 does the same).

Sequences never cross the ring's write point, where the newest record meets the oldest.
"""

from __future__ import annotations

import numpy as np

from .networks import VIEW


class SequenceReplay:
    def __init__(self, capacity: int, action_dim: int) -> None:
        self.capacity = capacity
        self.views = np.zeros((capacity, VIEW, VIEW), np.uint8)
        self.speeds = np.zeros(capacity, np.float32)
        self.actions = np.zeros((capacity, action_dim), np.float32)
        self.prev_actions = np.zeros((capacity, action_dim), np.float32)
        self.rewards = np.zeros(capacity, np.float32)
        self.cont = np.zeros(capacity, np.float32)
        self.first = np.zeros(capacity, np.float32)
        self.ptr = 0
        self.steps = 0

    def add(self, views: np.ndarray, speeds: np.ndarray, actions: np.ndarray,
            rewards: np.ndarray, terminal: np.ndarray) -> None:
        n = len(rewards)
        if n == 0:
            return
        idx = (self.ptr + np.arange(n)) % self.capacity
        a = np.asarray(actions, np.float32)[:, : self.actions.shape[1]]
        self.views[idx] = views
        self.speeds[idx] = np.nan_to_num(np.asarray(speeds, np.float32), nan=0.0)
        self.actions[idx] = a
        self.prev_actions[idx] = np.concatenate([np.zeros_like(a[:1]), a[:-1]])
        self.rewards[idx] = rewards
        self.cont[idx] = 1.0 - np.asarray(terminal, np.float32)
        self.first[idx] = 0.0
        self.first[idx[0]] = 1.0
        self.ptr = int((self.ptr + n) % self.capacity)
        self.steps = min(self.steps + n, self.capacity)

    def sample(self, rng: np.random.Generator, batch: int, length: int) -> np.ndarray:
        """(batch, length) slot indices of consecutive records; ``length`` must be <= steps."""
        if not 1 <= length <= self.steps:
            raise ValueError(f"cannot sample sequences of {length} from {self.steps} records")
        oldest = (self.ptr - self.steps) % self.capacity
        starts = rng.integers(0, self.steps - length + 1, size=batch)
        idx = (oldest + starts[:, None] + np.arange(length)[None, :]) % self.capacity
        return idx
