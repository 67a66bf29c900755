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


def import_donkeycar():
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar
    if "LOGLEVEL" not in os.environ:
        logging.getLogger("donkeycar").setLevel(logging.WARNING)
    return donkeycar


def new_vehicle():
    """A fresh donkeycar Vehicle (imported quietly)."""
    import_donkeycar()
    from donkeycar.vehicle import Vehicle

    return Vehicle()
