"""How many threads the trainer's torch may use: by default one core fewer than the machine.

torch's own default takes every core. Beside anything else busy (the sim car of the
one-machine setup, a second benchmark, a browser) the cores are then oversubscribed, and
OpenMP's worker threads, which spin while they wait for each other, lose most of their time to
being descheduled: on a 2-core machine with a car beside it one Dreamer update took 11.9 s with
2 threads and 1.8 s with 1. A trainer that leaves one core to the rest loses little when it is
alone on a many-core workstation and nothing like that when it is not (README, "Trainer
threads"). The car's own policy always runs on one thread (``vehicle._one_torch_thread``).

Order: ``--threads N`` given, else ``OMP_NUM_THREADS`` (the variable torch and OpenMP users
already set), else the cores this process may run on, less one, at least one.
"""

from __future__ import annotations

import os


def usable_cores() -> int:
    """Cores this process may run on (a container or ``taskset`` may allow fewer than exist)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def trainer_threads(requested: int | None = None, option: str = "--threads") -> int:
    """The thread count the rule above gives; a bad ``requested`` is named by ``option``."""
    if requested is not None:
        if requested < 1:
            raise ValueError(f"{option} must be >= 1, got {requested}")
        return requested
    env = os.environ.get("OMP_NUM_THREADS", "").strip()
    if env.isdigit() and int(env) >= 1:
        return int(env)
    return max(1, usable_cores() - 1)


def use_trainer_threads(requested: int | None = None, option: str = "--threads") -> int:
    """Set torch's intra-op threads for the calling thread (OpenMP keeps the setting per
    thread: call it on the thread that trains) and return the count."""
    import torch

    n = trainer_threads(requested, option)
    torch.set_num_threads(n)
    return n


def describe_default() -> str:
    """For help texts: the default on this machine, said once the same way everywhere."""
    return (f"torch threads for training (default: OMP_NUM_THREADS, else one fewer than the "
            f"cores, here {trainer_threads()}, so a car beside the trainer keeps a core)")
