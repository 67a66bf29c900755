"""What donkeycar keeps without end is bounded on our side (issue 26: a car over a long
session): its part profiler's timings and its tubs' exit hooks."""

import atexit

from donkey_l2d._donkeycar import PROFILE_LOOPS, close_tub, import_donkeycar
from donkey_l2d.safe_stop import new_safe_vehicle


class _Count:
    def __init__(self) -> None:
        self.n = 0

    def run(self) -> int:
        self.n += 1
        return self.n


def test_the_vehicle_keeps_a_bounded_window_of_part_timings(monkeypatch):
    monkeypatch.setattr("donkey_l2d._donkeycar.PROFILE_LOOPS", 50)
    veh = new_safe_vehicle()
    part = _Count()
    veh.add(part, outputs=["n"])
    veh.start(rate_hz=100_000, max_loop_count=1000)
    times = veh.profiler.records[part]["times"]
    assert part.n >= 1000 and 50 <= len(times) <= 100  # donkeycar's own: one per loop
    assert all(0 < t < 1 for t in times)  # durations, as its report reads them
    veh.profiler.report()  # donkeycar's report still runs on the window


def test_a_closed_tub_leaves_no_exit_hook_behind(tmp_path, monkeypatch):
    import_donkeycar()
    from donkeycar.parts.tub_v2 import Tub

    registered = []
    monkeypatch.setattr(atexit, "register", lambda f, *a, **k: registered.append(f) or f)
    unregistered = []
    monkeypatch.setattr(atexit, "unregister", unregistered.append)
    tub = Tub(str(tmp_path / "tub"), inputs=["n"], types=["int"])
    tub.write_record({"n": 1})
    close_tub(tub)
    assert registered and unregistered == registered[-1:]
    assert PROFILE_LOOPS >= 1000
