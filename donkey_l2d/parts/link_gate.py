"""When may the next episode start? The car's answer, from what the link says on its channel.

Only with weights from the trainer, and then (alternating) only with weights other than the
last episode drove with, by (run id, version): an identity test (:meth:`LinkGate._not_last_driven`),
the link having ordered them already (``agents.trust.is_newer``). With TRAIN_WHILE_DRIVING:
with the weights at hand (the newest, swapped in at the episode start) while at most
``drive_ahead`` of this car's episodes await training (unacked: the trainer acks an episode
once its updates are trained). A car that outran its trainer further would collect data with
an ever staler policy, fewer updates per driving step than either loop's schedule.

A car never waits without a word: a line after 3 s and then every 10 s saying what it waits
for, whether the broker answers at all (paho keeps reconnecting, with backoff) and how long
until it gives up; after ``wait_s`` (at once when the broker refused the car's login: the same
credentials cannot get an answer) it sets ``stop`` (a :class:`~donkey_l2d.safe_stop.StopOnEvent`
part ends the loop) with ``gave_up``, the one line the drive raises.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from .link import LinkStatus
from .pilot import PilotPart


@dataclass(frozen=True)
class LinkInfo:
    """Where the link talks to, for the gate's lines; ``probe`` says why a broker does not
    answer (a TCP connect: paho's reconnect loop keeps that to itself)."""

    host: str
    port: int
    car_id: str
    agent: str
    probe: Callable[[], str]


class LinkGate:
    """Part: ``run(link_status)`` keeps the link's latest :class:`LinkStatus`;
    :meth:`ready` is the episode manager's ``ready_check``. It is asked, not run: the
    manager asks only when it could start an episode, so the waiting clock runs, and the car
    falls back to its trusted weights, then and only then."""

    FIRST_WORD_S, EVERY_S = 3.0, 10.0

    def __init__(self, info: LinkInfo, pilot: PilotPart, train_while_driving: bool, quiet: bool,
                 stop: threading.Event, wait_s: float, drive_ahead: int = 1) -> None:
        self.info = info
        self.pilot = pilot
        self.train_while_driving = train_while_driving
        self.drive_ahead = drive_ahead
        self.quiet = quiet
        self.stop = stop
        self.wait_s = wait_s
        self.status = LinkStatus()
        self.driven: tuple[str, int] | None = None  #: (run id, version) of the last episode
        self.gave_up: str | None = None
        self.last_episode: str | None = None  #: id of the episode last handed to the link
        self._told_rejected = False
        self._waiting_since: float | None = None
        self._told = 0.0

    def run(self, status: LinkStatus | None) -> None:
        if status is not None:
            self.status = status

    def ready(self) -> bool:
        if self.status.refused:
            self.gave_up = self.status.refused
            self.stop.set()
            return False
        if self.train_while_driving:  # new weights alone say nothing: a --continuous
            # trainer publishes them every few seconds, its updates owed or not
            go = self.status.pending <= self.drive_ahead
        else:
            go = self._not_last_driven()
        ok = self._has_weights() and (go or self._last_rejected())
        self._tell_while_waiting(ok)
        return ok

    def episode_done(self, episode_id: str) -> None:
        """The episode just handed to the link drove the pilot's episode weights."""
        self.driven, self.last_episode = self.pilot.episode_weights_id, episode_id
        self._told_rejected = False

    def _not_last_driven(self) -> bool:
        """The next episode would drive weights other than the last one drove with. Identity,
        not ``is_newer``: the link passes on only newer weights already, and the trusted
        weights the pilot goes back to after dropping the ones an episode began with are
        older, yet must drive the next episode without waiting on the trainer."""
        return self.pilot.newest_weights_id != self.driven

    def _has_weights(self) -> bool:
        """Weights from the trainer fit to drive; or, when the only ones it has sent were
        dropped ones (its retained message after a restart), the car's trusted ones."""
        if not self.pilot.can_drive:
            return False
        if self.status.weights_version >= 0:
            return True
        return bool(self.status.dropped_refused) and self.driven is None and \
            self.pilot.back_to_trusted()

    def _last_rejected(self) -> bool:
        """The trainer refused the last episode (a check failed, or training on it diverged
        and was rolled back): no new weights will come for it, so drive on with these."""
        reason = self.status.rejected.get(self.last_episode) if self.last_episode else None
        if reason is not None and not self._told_rejected:
            self._told_rejected = True
            if not self.quiet:
                print(f"the trainer rejected the last episode ({reason}): the next one drives "
                      "with the weights at hand", flush=True)
        return reason is not None

    def _tell_while_waiting(self, ok: bool) -> None:
        now = time.monotonic()
        if ok:
            self._waiting_since = None
            return
        if self._waiting_since is None:
            self._waiting_since = now
            self._told = now - self.EVERY_S + self.FIRST_WORD_S
        waited = now - self._waiting_since
        if waited > self.wait_s:
            self._give_up()
        elif not self.quiet and now - self._told > self.EVERY_S:
            self._told = now
            print(self._waiting_line(waited), flush=True)

    def _waiting_line(self, waited: float) -> str:
        left = f"the car stops in {self.wait_s - waited:.0f} s (L2D_WEIGHTS_WAIT_S)"
        if self.status.connected:
            return f"waiting {waited:.0f} s for {self._awaited()}; {left}"
        return (f"broker {self.info.host}:{self.info.port} unreachable ({self.info.probe()}), "
                f"{waited:.0f} s so far: retrying; {left} unless it answers")

    def _awaited(self) -> str:
        """What the car waits for, and whether it can hear the trainer at all."""
        what = "the first weights"
        if not self.pilot.can_drive:
            what = f"new weights ({self.pilot.last_drop}: dropped, and none trusted to go back to)"
        elif self.train_while_driving and self.driven is not None:
            what = (f"the trainer to catch up ({self.status.pending} episodes await training, "
                    f"L2D_DRIVE_AHEAD = {self.drive_ahead})")
        elif self.driven is not None:
            run, version = self.driven
            what = f"weights newer than v{version}" + (f" of run {run}" if run else "")
        state = "connected" if self.status.connected else "NOT connected"
        says = self.status.trainer_says
        return f"{what} from the trainer ({state} to {self.info.host}:{self.info.port})" + (
            f"; it is {says}" if says else "")

    def _give_up(self) -> None:
        if self.status.connected:
            check = (f"is donkey-l2d-trainer running on that broker for car "
                     f"{self.info.car_id!r} and agent {self.info.agent!r}?")
        else:
            check = "is the broker up, and L2D_BROKER_URL right?"
        refused = self.status.rejected_weights
        self.gave_up = (f"waited {self.wait_s:g} s for {self._awaited()}: {check}"
                        + (f" ({refused} weights message(s) refused: see the log above)"
                           if refused else "")
                        + "; L2D_WEIGHTS_WAIT_S sets how long to wait")
        self.stop.set()
