"""What the tables of the comparison share: the real car's label, the suites' agents, Task 3's
drivers, how a number is written."""

from __future__ import annotations

#: the suites' agents (README's commands): always listed, so a look that lacks one says so
AGENTS = ("dreamer", "sac", "sac-pixels")
DRIVERS = ("expert", "imitation", "sac", "dreamer")
REAL = "real"


def num(v: float) -> str:
    return f"{v:.0f}" if float(v).is_integer() else f"{v:.1f}"
