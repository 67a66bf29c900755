"""How many threads the trainer's torch may use: every core, less one while a car on this
machine drives during training.

In the alternating loop the car stands still while the trainer trains (it waits for the new
weights), and a real car is another machine altogether: the update burst may take every core
(a Dreamer update on the 2-core AVX2 EPYC: 0.83 s on one thread, 0.55 s on two). Only when a
car on the same machine drives while the trainer trains (``TRAIN_WHILE_DRIVING`` with the sim
car beside it: ``--car-beside``) are the cores oversubscribed, and OpenMP's worker threads,
which spin while they wait for each other, then lose most of their time to being descheduled:
one Dreamer update took 11.9 s with 2 threads and 1.8 s with 1 beside an unpaced sim car. So
that trainer leaves the car a core. The car's own policy always runs on one thread
(``vehicle._one_torch_thread``).

Order: ``--threads N`` given, else ``OMP_NUM_THREADS`` (the variable torch and OpenMP users
already set), else the cores this process may run on (less one with a car beside), at least
one.
"""

from __future__ import annotations

import os

from .cpu import usable_cores


def trainer_threads(requested: int | None = None, option: str = "--threads",
                    car_beside: bool = False) -> int:
    """The thread count the rule above gives; a bad ``requested`` is named by ``option``."""
    if requested is not None:
        if requested < 1:
            raise ValueError(f"{option} must be >= 1, got {requested}")
        return requested
    env = os.environ.get("OMP_NUM_THREADS", "").strip()
    if env.isdigit() and int(env) >= 1:
        return int(env)
    return max(1, usable_cores() - (1 if car_beside else 0))


def use_trainer_threads(requested: int | None = None, option: str = "--threads",
                        car_beside: bool = False) -> int:
    """Set torch's intra-op threads for the calling thread (OpenMP keeps the setting per
    thread: call it on the thread that trains) and return the count."""
    import torch

    n = trainer_threads(requested, option, car_beside)
    torch.set_num_threads(n)
    return n


def describe_default() -> str:
    """For help texts: the default on this machine, said once the same way everywhere."""
    return (f"torch threads for training (default: OMP_NUM_THREADS, else every core, here "
            f"{trainer_threads()}; one fewer with a car driving beside the trainer)")
