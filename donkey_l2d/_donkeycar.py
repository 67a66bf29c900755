"""Import donkeycar without its side effects on our users' terminals.

``import donkeycar`` prints an ASCII banner and calls ``logging.basicConfig(level=INFO)``, which
floods the console with per-part INFO lines. We swallow the banner and turn donkeycar's own
loggers down to WARNING; a user's LOGLEVEL still applies to everything else.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys
import threading

_IMPORT_LOCK = threading.Lock()


def import_donkeycar():
    # redirect_stdout swaps the process-wide sys.stdout: only the first import may do it,
    # and only one thread at a time, or a racing thread restores the wrong stream
    with _IMPORT_LOCK:
        if "donkeycar" in sys.modules:
            import donkeycar
        else:
            with contextlib.redirect_stdout(io.StringIO()):
                import donkeycar
    if "LOGLEVEL" not in os.environ:  # ours print their own progress lines
        logging.getLogger("donkeycar").setLevel(logging.WARNING)
        logging.getLogger("donkey_l2d").setLevel(logging.WARNING)
        logging.getLogger("tornado").setLevel(logging.WARNING)  # web controller: a line a request
    return donkeycar


def new_vehicle():
    """A fresh donkeycar Vehicle (imported quietly)."""
    import_donkeycar()
    from donkeycar.vehicle import Vehicle

    return Vehicle()


def load_car_config(car_dir: str, myconfig: str = "myconfig.py"):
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
