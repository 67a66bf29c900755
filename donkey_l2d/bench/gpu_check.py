"""``donkey-l2d bench gpu``: a GPU machine checked end to end, its figures printed.

What a user with a GPU (or a session lent one) runs once: both Dreamer presets' and SAC's
seconds per update on CUDA, beside the same updates on this machine's CPU, then a short
Task 1 cell (Dreamer, Track 1, the room look) trained on CUDA through the whole loop (broker,
trainer, sim car), so the device path is exercised as the trainer runs it, not only timed.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from ..cpu import cpu_info
from .agent_speed import bench_updates, gpu_info
from .suite import RunKey
from .task1 import run_cell

#: (agent, preset, updates timed): few enough that the CPU column stays minutes, not hours
CASES = (("dreamer", "cpu", 10), ("dreamer", "paper", 3), ("sac", None, 30))


def bench_gpu(task1_steps: int = 3000, budget_min: float = 10.0, cpu_too: bool = True,
              work: str | Path | None = None, progress: bool = True) -> dict:
    from ..agents.torch_utils import pick_device

    try:
        pick_device("cuda")
    except ValueError as e:
        raise ValueError(f"bench gpu: nothing to check: {e}") from None
    rows = []
    for agent, preset, n in CASES:
        row = {"agent": agent, "preset": preset or "default",
               "cuda_s_per_update": bench_updates(agent, preset, n, device="cuda")["s_per_update"]}
        if cpu_too:
            row["cpu_s_per_update"] = bench_updates(agent, preset, n, device="cpu")["s_per_update"]
        rows.append(row)
    with tempfile.TemporaryDirectory(prefix="l2d-gpu-") as tmp:
        _, cell = run_cell(RunKey("dreamer", "1", 0), Path(work or tmp) / "task1", task1_steps,
                           budget_min=budget_min, device="cuda", progress=progress,
                           label="dreamer Track 1 on CUDA")
    return {"bench": "gpu", "gpu": gpu_info("cuda"), "cpu": cpu_info(), "updates": rows,
            "task1": {k: cell.get(k) for k in ("steps_to_first_full", "episodes_to_first_full",
                                                "driving_steps", "wall_s")}}


def print_gpu(result: dict) -> None:
    g = result["gpu"]
    print(f"GPU: {g['name']} ({g['memory_gib']} GiB, compute {g['capability']}, CUDA "
          f"{g['torch_cuda']}); CPU: {result['cpu']['model']} ({result['cpu']['isa']})")
    for r in result["updates"]:
        cpu = f", CPU {r['cpu_s_per_update']:.3f}" if "cpu_s_per_update" in r else ""
        print(f"  {r['agent']:8s} {r['preset']:8s} s per update: CUDA "
              f"{r['cuda_s_per_update']:.3f}{cpu}")
    t = result["task1"]
    got = t["steps_to_first_full"]
    print("  Task 1, Track 1, seed 0 on CUDA: " + (
        f"first full episode after {got} steps ({t['episodes_to_first_full']} episodes)"
        if got is not None else f"no full episode in {t['driving_steps']} steps")
        + f", {t['wall_s']} s wall clock")
