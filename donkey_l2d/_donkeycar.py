"""Import donkeycar without its side effects on our users' terminals.

``import donkeycar`` prints an ASCII banner and calls ``logging.basicConfig(level=INFO)``, which
floods the console with per-part INFO lines and, in a gymnasium user's program, takes over
their root logger. We swallow the banner, undo the root logger's setup and turn donkeycar's
own loggers down to WARNING; with LOGLEVEL set, donkeycar's setup stays (the user asked for
its lines).
"""

from __future__ import annotations

import atexit
import contextlib
import io
import logging
import os
import sys
import threading
import types
from collections.abc import Callable
from typing import Any

_IMPORT_LOCK = threading.Lock()


def import_donkeycar() -> types.ModuleType:
    # redirect_stdout swaps the process-wide sys.stdout: only the first import may do it,
    # and only one thread at a time, or a racing thread restores the wrong stream
    with _IMPORT_LOCK:
        if "donkeycar" in sys.modules:
            import donkeycar
        else:
            root = logging.getLogger()
            handlers, level = list(root.handlers), root.level
            with contextlib.redirect_stdout(io.StringIO()):
                import donkeycar
            if "LOGLEVEL" not in os.environ:  # a library must not configure the root logger
                root.handlers[:], root.level = handlers, level
    from donkeycar.parts import datastore_v2

    datastore_v2.atexit = _EXIT_HOOKS  # idempotent: see _ManifestExitHooks
    if "LOGLEVEL" not in os.environ:  # ours print their own progress lines
        logging.getLogger("donkeycar").setLevel(logging.WARNING)
        logging.getLogger("donkey_l2d").setLevel(logging.WARNING)
        logging.getLogger("tornado").setLevel(logging.WARNING)  # web controller: a line a request
    return donkeycar


class _ManifestExitHooks:
    """Stands in for the ``atexit`` module inside donkeycar's ``datastore_v2``, whose Manifest
    registers an exit hook per Tub and never removes it: the hook keeps the Manifest (and its
    catalogs) alive, ~40 KB per episode tub a car records or a trainer reads, without end.
    Hooks are still registered; :func:`close_tub` removes a closed tub's."""

    def __init__(self) -> None:
        self._hooks: dict[int, Callable[..., object]] = {}  #: id(manifest) -> its exit hook
        self._lock = threading.Lock()

    def register(self, hook: Callable[..., object], *args: object,
                 **kwargs: object) -> Callable[..., object]:
        atexit.register(hook, *args, **kwargs)
        closure = getattr(hook, "__closure__", None)
        owner = closure[0].cell_contents if closure else None
        if owner is not None:
            with self._lock:
                self._hooks[id(owner)] = hook
        return hook

    def release(self, manifest: Any) -> None:
        with self._lock:
            hook = self._hooks.pop(id(manifest), None)
        if hook is not None:
            atexit.unregister(hook)


_EXIT_HOOKS = _ManifestExitHooks()


def close_tub(tub: Any) -> None:
    """Close a donkeycar Tub and drop the exit hook that would keep it in memory."""
    tub.close()
    _EXIT_HOOKS.release(tub.manifest)


#: loops of part timings donkeycar's profiler keeps for its report at shutdown
PROFILE_LOOPS = 1_000


class _RecentTimes(list[float]):
    """donkeycar's ``PartProfiler`` appends one float per part per loop and never drops one:
    ~0.5 KB a loop for a car's 15 parts, 10 MB an hour at 20 Hz, and far more while a sim car
    waits for weights at full speed. This keeps the latest ``PROFILE_LOOPS`` (its report's
    percentiles need no more); a list still, so the profiler's slices and ``[-1]`` work."""

    def append(self, value: float) -> None:
        super().append(value)
        if len(self) > 2 * PROFILE_LOOPS:
            del self[:PROFILE_LOOPS]


def bounded_profiler() -> Any:
    """A donkeycar ``PartProfiler`` whose timings are bounded (:class:`_RecentTimes`)."""
    import_donkeycar()
    from donkeycar.vehicle import PartProfiler

    class BoundedProfiler(PartProfiler):
        def profile_part(self, p: object) -> None:
            self.records[p] = {"times": _RecentTimes()}

    return BoundedProfiler()


def new_vehicle() -> Any:
    """A fresh donkeycar Vehicle (imported quietly)."""
    import_donkeycar()
    from donkeycar.vehicle import Vehicle

    vehicle = Vehicle()
    vehicle.profiler = bounded_profiler()
    return vehicle


def load_car_config(car_dir: str, myconfig: str = "myconfig.py") -> Any:
    """config.py of ``car_dir`` overlaid by ``myconfig`` (a name beside it, or any path)."""
    import_donkeycar()
    from donkeycar.config import Config

    cfg = Config()
    config_path = os.path.join(car_dir, "config.py")
    if not os.path.exists(config_path):
        raise SystemExit(f"no config.py in {car_dir}: is this a car folder made by "
                         "`donkey createcar --template l2d`?")
    cfg.from_pyfile(config_path)
    mine = myconfig if os.path.isabs(myconfig) or os.sep in myconfig else \
        os.path.join(car_dir, myconfig)
    if os.path.exists(mine):
        personal = Config()
        personal.from_pyfile(mine)
        cfg.from_object(personal)
    elif myconfig != "myconfig.py":
        raise SystemExit(f"--myconfig {myconfig}: file not found")
    return cfg
