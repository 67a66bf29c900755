"""Car folders: put the l2d template where ``donkey createcar`` looks, and make cars from it.

donkeycar's ``createcar`` only looks in its own ``templates`` folder, so ``install-template``
copies ours there (idempotent: it rewrites only files whose content differs);
``uninstall-template`` removes them again (``pip uninstall`` does not: they are not the
package's files), leaving any file whose content is no longer ours.
"""

from __future__ import annotations

import contextlib
import io
import os
import types
from importlib import resources
from pathlib import Path
from typing import Any

from ._donkeycar import import_donkeycar

TEMPLATE_FILES = ("l2d.py", "cfg_l2d.py")
#: the car folder's train.py (not installed into donkeycar's folder: its train.py is shared
#: by all of donkeycar's templates)
CAR_TRAIN_FILE = "car_train.py"


def donkeycar_templates_dir() -> Path:
    import_donkeycar()
    from donkeycar.management import base

    return Path(base.TEMPLATES_PATH)


def install_template(target: Path | None = None) -> list[Path]:
    """Copy the l2d templates into donkeycar's templates folder; returns the files written."""
    target = target or donkeycar_templates_dir()
    if not os.access(target, os.W_OK):
        raise PermissionError(f"cannot write to donkeycar's templates folder {target}; "
                              "run with the permissions of the environment donkeycar lives in")
    written = []
    for name in TEMPLATE_FILES:
        src = resources.files("donkey_l2d.templates").joinpath(name).read_bytes()
        dst = target / name
        if not dst.exists() or dst.read_bytes() != src:
            dst.write_bytes(src)
            written.append(dst)
    return written


#: what ``uninstall_template`` did to a file
REMOVED, ABSENT, CHANGED = "removed", "not installed", "changed"


def uninstall_template(target: Path | None = None) -> list[tuple[Path, str]]:
    """Remove the files ``install_template`` wrote into donkeycar's templates folder.

    Only a file whose bytes are exactly the package's template is removed; a changed one is
    left in place. Idempotent. Returns ``(path, REMOVED | ABSENT | CHANGED)`` per file of
    ``TEMPLATE_FILES``.
    """
    target = target or donkeycar_templates_dir()
    done = []
    for name in TEMPLATE_FILES:
        src = resources.files("donkey_l2d.templates").joinpath(name).read_bytes()
        dst = target / name
        if not dst.is_file():
            done.append((dst, ABSENT))
        elif dst.read_bytes() != src:
            done.append((dst, CHANGED))
        else:
            if not os.access(target, os.W_OK):
                raise PermissionError(f"cannot remove {dst} from donkeycar's templates folder; "
                                      "run with the permissions of the environment donkeycar "
                                      "lives in")
            dst.unlink()
            done.append((dst, REMOVED))
    return done


def create_car(path: str | os.PathLike, overwrite: bool = False, quiet: bool = False) -> Path:
    """``donkey createcar --template l2d`` without needing ``install-template`` first."""
    install_template()
    from donkeycar.management.base import CreateCar

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        CreateCar().create_car(path=str(path), template="l2d", overwrite=overwrite)
    car = Path(os.path.expanduser(str(path))).resolve()
    if not quiet:
        print(out.getvalue().rstrip())
    replace_donkeycar_train_py(car, quiet=quiet)
    return car


def template_config(car: str | os.PathLike, **overrides: Any) -> Any:
    """The donkeycar config of a car made from the l2d template at ``car`` (its config.py,
    read as it would be there, so its paths point into ``car``), with ``overrides`` set as
    that car's myconfig.py would set them. Cars driven in-process (the benchmarks) run on
    the template's real settings this way, not on a stand-in that could drift from them."""
    import_donkeycar()
    from donkeycar.config import Config

    source = resources.files("donkey_l2d.templates").joinpath("cfg_l2d.py").read_text()
    config_py = types.ModuleType("config")
    config_py.__file__ = os.path.join(os.fspath(car), "config.py")
    exec(compile(source, config_py.__file__, "exec"), config_py.__dict__)
    cfg = Config()
    cfg.from_object(config_py)
    cfg.from_object(types.SimpleNamespace(**overrides))
    return cfg


def replace_donkeycar_train_py(car: str | os.PathLike, quiet: bool = False) -> bool:
    """``createcar`` copies donkeycar's TensorFlow ``train.py`` into every car; in an l2d car
    that cannot run, so put ours (the imitation pilot) in its place. Only a train.py that is
    still byte for byte donkeycar's is replaced (or a missing one written): an edited one is
    the user's. ``manage.py`` calls this too, for cars made by ``donkey createcar``. Returns
    whether it wrote the file."""
    dst = Path(car) / "train.py"
    ours = resources.files("donkey_l2d.templates").joinpath(CAR_TRAIN_FILE).read_bytes()
    if dst.exists():
        current = dst.read_bytes()
        if current == ours or current != (donkeycar_templates_dir() / "train.py").read_bytes():
            return False
    dst.write_bytes(ours)
    dst.chmod(0o755)
    if not quiet:
        print(f"{dst}: donkey-l2d's train.py (the imitation pilot; donkeycar's needs "
              "TensorFlow): python train.py --tubs data --model models/imitation.l2dw")
    return True
