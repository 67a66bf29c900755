"""``donkey-l2d bench soak``: the trainer and a sim car as two processes, for hundreds of
episodes: does either one's memory grow, does any episode go missing?

A leak of a few hundred KB an episode is invisible in a test and fills a Pi in a day of
training; an episode lost between the car and the trainer is a silent hole in the replay. So
this runs them as they run for real, ``donkey-l2d-trainer --embedded-broker`` and ``manage.py
drive --sim`` in a car folder of the l2d template (short episodes: the loop, not the driving,
is under test), samples each process's resident memory (``VmRSS``) once its first episodes are
through (start-up and first-use allocations are not leaks) and at the end, and counts the
episodes on both disks: sent (the car's tubs), acked (the link's ``.l2d_acked`` marker),
stored (the trainer's episode folders), lost (sent, never stored).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from ..carfolder import create_car
from ..parts.link import ACKED, REJECTED
from ..protocol.framing import ProtocolError
from ..trainer.loop import stop_process
from ..tubs import episode_id_of

#: the goal: each process grows less than this from the warm sample to the end, percent
MAX_GROWTH_PCT = 10.0
#: no episode sent or stored for this long: the run is stuck, stop it and report what it has
STALL_S = 180.0
POLL_S = 0.2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float | None:
    """Resident memory of a live process, MiB (None once it has exited)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    kb = next((line.split()[1] for line in status.splitlines() if line.startswith("VmRSS:")),
              None)
    return None if kb is None else int(kb) / 1024


class _Memory:
    """One process's samples: the first after the warm-up, the last before ``done`` (the car
    tearing down after its last episode is not its steady state), the peak."""

    def __init__(self) -> None:
        self.start: float | None = None
        self.end: float | None = None
        self.peak = 0.0
        self.done = False

    def sample(self, pid: int, warm: bool) -> None:
        mb = rss_mb(pid)
        if mb is None:
            return
        self.peak = max(self.peak, mb)
        if warm and self.start is None:
            self.start = mb
        if not self.done:
            self.end = mb

    def report(self) -> dict:
        growth = None if not self.start or self.end is None else \
            round(100.0 * (self.end - self.start) / self.start, 2)
        return {"start": _round(self.start), "end": _round(self.end), "peak": _round(self.peak),
                "growth_pct": growth}


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 1)


def _tubs(folder: Path, pattern: str = "*") -> list[Path]:
    return sorted(p for p in folder.glob(pattern) if p.is_dir() and not p.name.startswith("."))


def _car(out: Path, steps: int) -> Path:
    car = create_car(out / "car", quiet=True)
    with open(car / "myconfig.py", "a") as f:
        f.write(f"\n# written by donkey-l2d bench soak\nSIM = True\n"
                f"L2D_MAX_EPISODE_STEPS = {steps}\nL2D_WARMUP_STEPS = 0\n")
    return car


def _start(cmd: list[str], cwd: Path, log: Path) -> subprocess.Popen:
    with open(log, "w") as f:  # the child holds its own copy of the descriptor
        return subprocess.Popen(cmd, cwd=cwd, stdout=f, stderr=subprocess.STDOUT,
                                start_new_session=True,  # a Ctrl-C here stops them via _stop
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})


def bench_soak(episodes: int = 200, steps: int = 50, out: str | Path | None = None,
               agent: str = "example") -> dict:
    if episodes < 1 or steps < 2:
        raise ValueError(f"--episodes must be >= 1 and --steps >= 2, got {episodes}, {steps}")
    if not Path("/proc/self/status").exists():
        raise RuntimeError("bench soak reads resident memory from /proc: Linux only")
    out = Path(out or f"runs/soak-{time.strftime('%Y%m%d-%H%M%S')}").resolve()
    out.mkdir(parents=True, exist_ok=True)
    car, data, port = _car(out, steps), out / "trainer", _free_port()
    t0 = time.monotonic()
    trainer = _start([sys.executable, "-m", "donkey_l2d.trainer.service", "--agent", agent,
                      "--embedded-broker", "--port", str(port), "--data-dir", str(data)],
                     out, out / "trainer.log")
    with contextlib.ExitStack() as stack:
        stack.callback(stop_process, trainer)
        driver = _start([sys.executable, "manage.py", "drive", "--model", agent, "--sim",
                         "--broker", f"mqtt://127.0.0.1:{port}", "--episodes", str(episodes)],
                        car, out / "car.log")
        stack.callback(stop_process, driver)
        memory, stalled = _watch(trainer, driver, car / "data", data / "episodes", out,
                                 warm=max(1, min(10, episodes // 10)), episodes=episodes)
        car_exit = driver.wait() if not stalled else stop_process(driver)
        trainer_exit = stop_process(trainer)
    result = _count(car / "data", data)
    result.update(bench="soak", agent=agent, episodes=episodes, steps=steps,
                  wall_s=round(time.monotonic() - t0, 1), stalled=stalled, car_exit=car_exit,
                  trainer_exit=trainer_exit, rss_mb={k: m.report() for k, m in memory.items()},
                  out=str(out))
    result["ok"] = _ok(result, episodes)
    (out / "soak.json").write_text(json.dumps(result, indent=2))
    return result


def _watch(trainer: subprocess.Popen, driver: subprocess.Popen, sent_dir: Path, stored_dir: Path,
           logs: Path, warm: int, episodes: int) -> tuple[dict[str, _Memory], bool]:
    """Sample memory until the car has driven its episodes and each is stored or refused (or
    ``STALL_S`` pass without progress); returns the samples and whether it stalled."""
    memory = {"trainer": _Memory(), "car": _Memory()}
    progress, last_change = None, time.monotonic()
    while True:
        for name, proc in (("trainer", trainer), ("car", driver)):
            if proc.poll() not in (None, 0):
                raise RuntimeError(f"the {name} exited with code {proc.returncode}: "
                                   f"{_tail(logs / f'{name}.log')}")
        sent = _tubs(sent_dir, "episode-*")
        stored = len(_tubs(stored_dir))
        memory["car"].done = len(sent) >= episodes  # before sampling: it may be tearing down
        memory["trainer"].sample(trainer.pid, warm=stored >= warm)
        memory["car"].sample(driver.pid, warm=len(sent) >= warm)
        refused = sum((t / REJECTED).exists() for t in sent)
        if driver.poll() == 0 and stored + refused >= len(sent):
            return memory, False
        if (len(sent), stored) != progress:
            progress, last_change = (len(sent), stored), time.monotonic()
        elif time.monotonic() - last_change > STALL_S:
            return memory, True
        time.sleep(POLL_S)


def _tail(log: Path, n: int = 1500) -> str:
    try:
        return log.read_text()[-n:]
    except OSError:
        return "(no log)"


def _count(sent_dir: Path, data: Path) -> dict:
    """Episodes by id on both sides; a tub that cannot be read counts by its folder name."""
    sent = _tubs(sent_dir, "episode-*")
    stored = _tubs(data / "episodes")
    sent_ids = {_episode_id(t) for t in sent}
    stored_ids = [_episode_id(t) for t in stored]
    index = _checkpoint_index(data)
    return {"sent": len(sent), "acked": sum((t / ACKED).exists() for t in sent),
            "rejected": sum((t / REJECTED).exists() for t in sent), "stored": len(stored),
            "trained": len(index), "lost": len(sent_ids - set(stored_ids)),
            "duplicates": (len(stored_ids) - len(set(stored_ids))) + (len(index) - len(set(index)))}


def _episode_id(tub: Path) -> str:
    try:
        return episode_id_of(tub)
    except ProtocolError:
        return tub.name


def _checkpoint_index(data: Path) -> list[str]:
    """The replay index of the trainer's last checkpoint (every episode it trained on)."""
    try:
        return list(json.loads((data / "checkpoint" / "state.json").read_text())["index"])
    except (OSError, ValueError, KeyError, TypeError):
        return []


def _ok(r: dict, episodes: int) -> bool:
    growth = [m["growth_pct"] for m in r["rss_mb"].values()]
    return (not r["stalled"] and r["car_exit"] == 0 and r["sent"] == episodes
            and r["lost"] == 0 and r["duplicates"] == 0
            and all(g is not None and g < MAX_GROWTH_PCT for g in growth))


def describe(r: dict) -> str:
    """The human-readable report of :func:`bench_soak`."""
    lines = [f"{r['episodes']} episodes of {r['steps']} steps in {r['wall_s']} s"
             + (" (STALLED)" if r["stalled"] else "")]
    for name, m in r["rss_mb"].items():
        lines.append(f"{name:>8}: RSS {m['start']} -> {m['end']} MiB ({m['growth_pct']} %), "
                     f"peak {m['peak']} MiB")
    lines.append(f"sent {r['sent']}, acked {r['acked']}, rejected {r['rejected']}, stored "
                 f"{r['stored']}, trained {r['trained']}, lost {r['lost']}, duplicates "
                 f"{r['duplicates']}")
    lines.append(("OK" if r["ok"] else f"FAIL (goal: growth < {MAX_GROWTH_PCT:g} %, nothing "
                  f"lost; car exit {r['car_exit']})") + f"; details: {r['out']}/soak.json")
    return "\n".join(lines)
