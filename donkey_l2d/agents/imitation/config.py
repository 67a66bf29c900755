"""Training hyperparameters of the imitation baseline: one frozen dataclass, every field with
its unit and source ("donkeycar" = donkeycar 5.3's ``cfg_complete.py`` / KerasCategorical,
"ours" = our choice, with the reason). The network itself is fixed (``network.py``): the
car checks weights against it, so it is not configurable here."""

from __future__ import annotations

from dataclasses import dataclass

from ...tasks import TASKS
from ..base import AgentConfig


@dataclass(frozen=True)
class ImitationConfig(AgentConfig):
    LABEL = "imitation"

    task: str = "speed"
    """Which task's actions to learn: "speed" (Task 3: steering + speed set-point) or "steer"
    (Task 1: steering; the speed head is not trained and the car ignores it)."""
    epochs: int = 20
    """Most passes over the training records (donkeycar: 100; ours: 20: an epoch of 10k
    records takes ~20 s on one CPU thread, and on 10 expert episodes validation loss stopped
    improving at epoch 14, so early stopping ended the run at 19)."""
    batch: int = 128
    """Records per gradient step (donkeycar BATCH_SIZE)."""
    lr: float = 1e-3
    """Adam learning rate (donkeycar LEARNING_RATE, Keras' Adam default)."""
    val_fraction: float = 0.1
    """Records held out for validation and early stopping, drawn at random as donkeycar does
    (donkeycar: 0.2). Neighbouring frames are near duplicates, so validation is optimistic
    about new tracks or lighting; it still stops training once the net only fits noise."""
    patience: int = 5
    """Epochs without a validation improvement before stopping (donkeycar
    EARLY_STOP_PATIENCE); the best epoch's weights are the ones written."""
    min_delta: float = 5e-4
    """Smallest validation loss decrease that counts as an improvement (donkeycar MIN_DELTA)."""
    steering_weight: float = 0.5
    """Weight of the steering cross-entropy (donkeycar: 0.5)."""
    speed_weight: float = 0.5
    """Weight of the speed (throttle) cross-entropy (donkeycar: 0.5). Equal weights: in
    Task 3 a set-point too high for the next bend leaves the track as surely as a late turn,
    and at chance both losses have the same scale (ln 15 vs ln 20). Task "steer" uses 0."""
    min_records: int = 100
    """Fewest usable records to train on (ours: a floor against training on a stub; 100 steps
    are 5 s of driving, under a lap of Track 1, and the clone that drove 1000-step episodes
    had 10,000)."""
    seed: int = 0
    """Seeds the initial weights, the validation split, the batch order and dropout."""

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, why: str) -> None:
            if not ok:
                raise ValueError(f"imitation: {name} = {getattr(self, name)!r}: {why}")

        need(self.task in TASKS, "task", f"must be one of {', '.join(TASKS)}")
        need(self.epochs >= 1, "epochs", "must be >= 1")
        need(self.batch >= 1, "batch", "must be >= 1")
        need(self.lr > 0, "lr", "must be > 0")
        need(0 < self.val_fraction < 1, "val_fraction", "must be in (0, 1)")
        need(self.patience >= 1, "patience", "must be >= 1")
        need(self.min_records >= 2, "min_records", "must be >= 2")
