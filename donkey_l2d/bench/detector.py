"""``bench_detector``: the camera-only disengagement detector against the sim's ground truth.

Two kinds of episodes per track, both with the camera's per-episode lighting variation on
(``SimConfig`` defaults, so about 3 % glare and 3 % dim episodes ride along):

* **departures**: the expert drives, then after a random number of steps a perturbation
  drawn per episode takes over until the car leaves the track: either a *hold* (a fixed
  steering command, +-0.3..1: sharp, nose-first exits) or a *drift* (a steering bias added
  to the expert that grows by 0.002-0.01 per step: slow, grazing exits the expert fights).
  The departure is the step where ``truth.off_track`` first becomes True (no part of the
  car on the band). It is *caught within 2 steps* when the detector is disengaged at that
  step or at most 2 steps later; the detector is latched, so an earlier alarm also catches it.
* **clean laps**: the expert alone, ``clean_steps`` steps (1000 = 3+ laps) per episode.

False positives per 1000 steps: per episode, the first step where the detector is
disengaged while the truth says on-track counts once, divided by the on-track steps. In
departure episodes most alarms come a few steps *before* the departure, because the camera
strip lies at the front bumper while the truth waits for the rear bumper to leave the band;
``anticipated`` alarms (at most ``lead_window`` steps before a departure) are therefore
reported apart from ``spurious`` ones, beside the strict number.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from ..parts.disengagement import DisengagementDetector
from ..parts.speed_controller import PDSpeedController
from ..sim.expert import ExpertDriver
from ..sim.world import SimConfig, SimWorld
from ..tasks import MAX_EPISODE_STEPS

#: a departure is caught when the detector is disengaged at most this many steps after it
CATCH_STEPS = 2
#: steps after a departure we keep driving, to tell late detections from misses
LATE_HORIZON = 20
#: alarms at most this many steps (1 s at 20 Hz) before a departure count as anticipated
LEAD_WINDOW = 20


@dataclass
class _Episode:
    kind: str  # "hold", "drift" or "clean"
    regime: str
    steps: int
    on_track_steps: int
    alarm: int | None  # step the detector first said disengaged (manual never pressed)
    departure: int | None  # step truth.off_track first became True

    @property
    def false_alarm(self) -> bool:
        return self.alarm is not None and (self.departure is None or self.alarm < self.departure)

    @property
    def lead(self) -> int | None:
        """Steps the alarm came before the departure (negative: after it)."""
        if self.alarm is None or self.departure is None:
            return None
        return self.departure - self.alarm


def _regime(world: SimWorld) -> str:
    lighting = getattr(getattr(world, "renderer", None), "lighting", None)
    return str(getattr(lighting, "regime", "unknown"))


class _Perturbation:
    """Per-episode perturbation of the expert's steering, active from step ``start``."""

    def __init__(self, rng: np.random.Generator, kind: str, start: int) -> None:
        self.kind, self.start = kind, start
        sign = float(rng.choice([-1.0, 1.0]))
        self.hold = sign * float(rng.uniform(0.3, 1.0))
        self.ramp = sign * float(rng.uniform(0.002, 0.01))

    def __call__(self, step: int, expert_steering: float) -> float:
        if self.kind == "clean" or step < self.start:
            return expert_steering
        if self.kind == "hold":
            return self.hold
        bias = self.ramp * (step - self.start + 1)
        return float(np.clip(expert_steering + bias, -1.0, 1.0))


def _drive(world: SimWorld, expert: ExpertDriver, detector: DisengagementDetector,
           perturb: _Perturbation, max_steps: int, seed: int) -> _Episode:
    """One episode; the driving (hence lighting, noise, departures) does not depend on the
    detector, so detector settings compare on identical episodes."""
    pd = PDSpeedController()
    world.reset(seed=seed)
    detector.reset()
    regime = _regime(world)
    alarm = departure = None
    on_track = 0
    obs = world.observe()
    detector.run(obs.image)  # the frame the first action is taken on
    for i in range(max_steps):
        t = world.truth
        angle, setpoint = expert.act(t.x, t.y, t.heading, obs.speed)
        t = world.step(perturb(i, angle), pd.run(setpoint, obs.speed))
        obs = world.observe()
        disengaged, _ = detector.run(obs.image)
        if departure is None and t.off_track:
            departure = t.step
        if departure is None:
            on_track += 1
        if disengaged and alarm is None:
            alarm = t.step
        if departure is not None and t.step - departure >= LATE_HORIZON:
            break
    return _Episode(perturb.kind, regime, world.truth.step, on_track, alarm, departure)


def _per_1000(count: int, steps: int) -> float | None:
    return round(1000.0 * count / steps, 3) if steps else None


def _summarise(eps: list[_Episode]) -> dict:
    dep = [e for e in eps if e.kind != "clean" and e.departure is not None]
    pert = [e for e in eps if e.kind != "clean"]
    clean = [e for e in eps if e.kind == "clean"]
    caught = [e for e in dep if e.lead is not None and e.lead >= -CATCH_STEPS]
    leads = np.array([e.lead for e in caught], dtype=float)
    early = [e for e in caught if e.lead is not None and e.lead > LEAD_WINDOW]
    late = [e for e in dep if e.lead is not None and e.lead < -CATCH_STEPS]
    pert_on = sum(e.on_track_steps for e in pert)
    pert_fa = [e for e in pert if e.false_alarm]
    spurious = [e for e in pert_fa if e.lead is None or e.lead > LEAD_WINDOW]
    clean_on = sum(e.on_track_steps for e in clean)
    clean_fa = [e for e in clean if e.false_alarm]
    return {
        "departures": {
            "episodes": len(pert), "departures": len(dep),
            "by_kind": dict(Counter(e.kind for e in dep)),
            "caught_within_2": len(caught),
            "catch_rate_within_2": round(len(caught) / len(dep), 4) if dep else None,
            "late": len(late), "missed": len(dep) - len(caught) - len(late),
            "lead_steps_median": float(np.median(leads)) if leads.size else None,
            "lead_steps_max_anticipated": (float(leads[leads <= LEAD_WINDOW].max())
                                           if (leads <= LEAD_WINDOW).any() else None),
            "caught_by_a_spurious_alarm": len(early),
            "on_track_steps": pert_on,
            "false_alarms": len(pert_fa),
            "fp_per_1000": _per_1000(len(pert_fa), pert_on),
            "spurious_false_alarms": len(spurious),
            "spurious_fp_per_1000": _per_1000(len(spurious), pert_on),
        },
        "clean": {
            "episodes": len(clean), "on_track_steps": clean_on,
            "left_track": sum(e.departure is not None for e in clean),
            "false_alarms": len(clean_fa), "fp_per_1000": _per_1000(len(clean_fa), clean_on),
        },
        "lighting": dict(Counter(e.regime for e in eps)),
        "spurious_false_alarm_lighting": dict(Counter(e.regime for e in eps
                                             if e.false_alarm and (e.lead is None
                                                                   or e.lead > LEAD_WINDOW))),
    }


def _track_offset(track: str) -> int:
    return sum(ord(c) for c in str(track))


def _run_track(track: str, episodes: int, clean_episodes: int, clean_steps: int,
               max_steps: int, seed: int, detector_kwargs: dict, look: str = "room"
               ) -> list[_Episode]:
    # one world seed per track (floor texture, lighting draws), derived from the bench seed
    world = SimWorld(SimConfig(track=track, seed=seed * 1000 + _track_offset(track), look=look))
    expert = ExpertDriver(world.track, world.car.p)
    detector = DisengagementDetector(**detector_kwargs)
    rng = np.random.default_rng([seed, _track_offset(track)])
    eps = []
    for i in range(episodes + clean_episodes):
        ep_seed = int(rng.integers(2**31))
        if i < episodes:
            kind = "hold" if i % 2 == 0 else "drift"
            start = int(rng.integers(20, max(21, max_steps // 2)))
            perturb, steps = _Perturbation(rng, kind, start), max_steps
        else:
            perturb, steps = _Perturbation(rng, "clean", 0), clean_steps
        eps.append(_drive(world, expert, detector, perturb, steps, ep_seed))
    return eps


def bench_detector(tracks: tuple[str, ...] = ("1", "2", "3"), episodes: int = 40,
                   clean_episodes: int = 5, clean_steps: int = MAX_EPISODE_STEPS,
                   max_steps: int = MAX_EPISODE_STEPS,
                   seed: int = 0, detector_kwargs: dict | None = None, look: str = "room"
                   ) -> dict:
    """Catch rate within 2 steps and false positives per 1000 on-track steps, per track and
    overall (module docstring). ``episodes`` departure episodes (half holds, half drifts) and
    ``clean_episodes`` expert episodes of ``clean_steps`` per track; ``detector_kwargs`` go
    to :class:`DisengagementDetector` (defaults: the L2D numbers, debounce 2). JSON-friendly.
    """
    for name, v in (("episodes", episodes), ("clean_episodes", clean_episodes)):
        if v < 0:
            raise ValueError(f"bench_detector: {name} must be >= 0, got {v}")
    if clean_steps < 1 or max_steps < 1:
        raise ValueError(f"bench_detector: clean_steps and max_steps must be >= 1, got "
                         f"{clean_steps}, {max_steps}")
    detector_kwargs = dict(detector_kwargs or {})
    det = DisengagementDetector(**detector_kwargs)  # validates the kwargs before any driving
    t0 = time.perf_counter()
    per_track, everything = {}, []
    for track in tracks:
        eps = _run_track(track, episodes, clean_episodes, clean_steps, max_steps, seed,
                         detector_kwargs, look)
        per_track[str(track)] = _summarise(eps)
        everything += eps
    wall = time.perf_counter() - t0
    steps = sum(e.steps for e in everything)
    return {
        "bench": "detector", "seed": seed, "look": look, "tracks": [str(t) for t in tracks],
        "detector": {"roi": list(det.roi), "dark_level": det.dark_level,
                     "min_dark_fraction": det.min_dark_fraction, "debounce": det.debounce},
        "catch_steps": CATCH_STEPS, "lead_window": LEAD_WINDOW,
        "per_track": per_track, "overall": _summarise(everything),
        "steps": steps, "wall_s": round(wall, 2),
        "steps_per_s": round(steps / wall, 1) if wall > 0 else math.inf,
    }
