"""Car folders: ``donkey-l2d install-template``, ``uninstall-template`` and ``createcar``."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .common import Subparsers


def add_parser(sub: Subparsers) -> None:
    sub.add_parser("install-template", allow_abbrev=False,
                   help="make `donkey createcar --template l2d` work (idempotent)",
                   ).set_defaults(func=run_install_template)
    sub.add_parser("uninstall-template", allow_abbrev=False,
                   help="remove the files install-template put in donkeycar's templates "
                   "folder (pip uninstall leaves them); a file changed since is kept",
                   ).set_defaults(func=run_uninstall_template)
    p = sub.add_parser("createcar", allow_abbrev=False,
                       help="make an L2D car folder (no install-template needed)")
    p.add_argument("--path", required=True, help="the car folder to create, e.g. ~/mycar")
    p.add_argument("--overwrite", action="store_true", help="replace manage.py and config.py")
    p.set_defaults(func=run_createcar)


def run_install_template(args: argparse.Namespace) -> int:
    from ..carfolder import donkeycar_templates_dir, install_template

    written = install_template()
    where = donkeycar_templates_dir()
    print(f"l2d template {'installed in' if written else 'already up to date in'} {where}")
    print("now: donkey createcar --path ~/mycar --template l2d")
    return 0


def run_uninstall_template(args: argparse.Namespace) -> int:
    from ..carfolder import CHANGED, REMOVED, uninstall_template

    for path, what in uninstall_template():
        if what == REMOVED:
            print(f"removed {path}")
        elif what == CHANGED:
            print(f"left {path}: its content is not the l2d template's (changed since "
                  "install-template); remove it by hand if it is not yours")
        else:
            print(f"not installed: {path}")
    return 0


def run_createcar(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..carfolder import create_car

    where = Path(args.path).expanduser().absolute()
    if not where.parent.is_dir():
        raise ValueError(f"--path {args.path}: the folder {where.parent} does not exist (create "
                         "it first, or give a path in an existing folder)")
    try:
        path = create_car(args.path, overwrite=args.overwrite)
    except OSError as e:
        raise ValueError(f"--path {args.path}: cannot create the car folder there "
                         f"({e.strerror or e}); give a folder you can write to") from e
    print(f"L2D car ready: cd {path} && python manage.py drive --sim --model expert --episodes 1")
    return 0
