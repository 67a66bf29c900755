"""``donkey-l2d bench startup``: what starting the car costs, in seconds and in memory.

Each run is a fresh Python process that builds the sim car as ``manage.py drive --sim --model
<agent>`` does (the policy, every part and, for an agent that learns, the link to a broker
that this process runs) and takes one step of the pilot. It reports the wall seconds from
spawning the process to the car built (interpreter start-up included), the process's peak
resident memory and how many modules it imported: a Pi 4 pays all three at every start, and
the modules say where they go. The median over runs smooths out the disk cache.

The car is built with ``vehicle._build`` rather than driven: a learning car with a link waits
for a trainer's weights before it drives at all.
"""

from __future__ import annotations

import contextlib
import json
import statistics
import subprocess
import sys
import time
from typing import TYPE_CHECKING

from ..agents import get_agent

if TYPE_CHECKING:
    from ..embedded_broker import EmbeddedBroker

#: the car's process: builds the car for each agent in turn, prints one JSON line
_CAR = """
import json, resource, sys, tempfile, time
from pathlib import Path

from donkey_l2d import vehicle
from donkey_l2d.config import L2DSettings
from donkey_l2d.safe_stop import shutdown_all


class Cfg:
    SIM = True


request = json.loads(sys.argv[1])
with tempfile.TemporaryDirectory() as car:
    for agent in request["agents"]:
        settings = L2DSettings.from_cfg(Cfg(), L2D_MODEL=agent, L2D_BROKER_URL=request["broker"])
        built = vehicle._build(settings, Cfg(), 1, Path(car), quiet=True)
        built_at = time.time()
        built.pilot.run(built.world.render(), 0.0, True)
        shutdown_all(reversed(built.parts))
maxrss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"built_at": built_at, "modules": sorted(sys.modules),
                  "maxrss_kb": maxrss // 1024 if sys.platform == "darwin" else maxrss}))
"""

CAR_TIMEOUT_S = 180.0


def car_process(agents: list[str], broker: str | None = None) -> dict:
    """Build the sim car for each of ``agents`` in one fresh process; ``broker`` is the URL its
    link connects to (needed by, and only by, agents that learn). Returns ``built_s`` (spawn
    to the last car built), ``maxrss_kb`` (peak resident memory) and ``modules`` (every module
    name the process imported)."""
    request = json.dumps({"agents": agents, "broker": broker})
    spawned = time.time()
    try:
        proc = subprocess.run([sys.executable, "-c", _CAR, request], capture_output=True,
                              text=True, timeout=CAR_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        raise RuntimeError(f"the car for {', '.join(agents)} was not built within "
                           f"{CAR_TIMEOUT_S:.0f} s") from None
    if proc.returncode != 0:
        raise RuntimeError(f"the car for {', '.join(agents)} failed to start "
                           f"(exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    result = json.loads(proc.stdout.splitlines()[-1])
    return {"built_s": result.pop("built_at") - spawned, **result}


def _broker_for(agent: str) -> contextlib.AbstractContextManager[EmbeddedBroker | None]:
    """A learning agent's car builds a link, so it needs a broker to connect to; the others
    refuse one."""
    if get_agent(agent).make_learner is None:
        return contextlib.nullcontext()
    from ..embedded_broker import EmbeddedBroker

    return EmbeddedBroker()


def bench_startup(agent: str = "dreamer", runs: int = 3) -> dict:
    if runs < 1:
        raise ValueError(f"--runs must be >= 1, got {runs}")
    with _broker_for(agent) as broker:
        url = broker.url if broker is not None else None
        results = [car_process([agent], url) for _ in range(runs)]
    return {"bench": "startup", "agent": agent, "runs": runs,
            "built_s": round(statistics.median(r["built_s"] for r in results), 3),
            "peak_rss_mib": round(statistics.median(r["maxrss_kb"] for r in results) / 1024, 1),
            "modules": int(statistics.median(len(r["modules"]) for r in results))}
