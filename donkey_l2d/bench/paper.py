"""The real car's results (L2D_FACTS "Results to beat": the paper and its public logs) in one
place, so the report, the compare page and Task 3 print the same real-car numbers."""

from __future__ import annotations

#: runs per track behind each real-car Task 1 median
RUNS = 5
#: steps to the first full episode per track: (median, low, high, runs that never got there)
TASK1_STEPS = {"dreamer": {"1": (900, 500, 1700, 0), "2": (1500, 800, 2300, 0),
                           "3": (1700, 1600, 3700, 0)},
               "sac": {"1": (4400, 1900, 7700, 0), "2": (5100, 4000, 5400, 2),
                       "3": (3900, 1600, 8300, 0)}}
#: the facts give Dreamer's episodes to the first full one only as a range over all tracks,
#: and no disengagement counts (only "SAC+VAE needs about twice as many as Dreamer")
TASK1_EPISODES = {"dreamer": (9, 20)}
#: what the paper says of an agent it did not run on the real car
TASK1_ELSEWHERE = {"sac-pixels": "never (the paper's sim)"}
#: Task 2, % of the maximum return, trained on (row) x driven on (column): (SAC+VAE, Dreamer)
TASK2: dict[str, dict[str, tuple[float, float]]] = {
    "1": {"1": (100, 100), "2": (100, 100), "3": (100, 100)},
    "2": {"1": (100, 100), "2": (50.6, 89.7), "3": (94.8, 47.8)},
    "3": {"1": (21.7, 98.9), "2": (22.3, 25.0), "3": (100, 100)}}
#: which of TASK2's pair an agent is
TASK2_COLUMN = {"sac": 0, "dreamer": 1}
#: Task 3, mean flying lap on Track 1 in seconds (the paper's expert is a human)
LAPS = {"expert": 5.82, "imitation": 6.62, "sac": 4.92, "dreamer": 5.79}


def k(steps: float) -> str:
    return f"{steps / 1000:.1f}k"


def task1_medians(agent: str) -> str:
    """The agent's real-car medians per track as one short cell ("" when the paper has none)."""
    if agent not in TASK1_STEPS:
        return TASK1_ELSEWHERE.get(agent, "")
    cells = []
    for med, _, _, never in TASK1_STEPS[agent].values():
        cells.append(k(med) + (f" ({never} of {RUNS} runs never)" if never else ""))
    return " / ".join(cells)
