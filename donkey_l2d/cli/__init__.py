"""``donkey-l2d``: the project's command line, one module per command group.

Each module's ``add_parser(subparsers)`` registers its command(s), each parser with
``set_defaults(func=run_...)``; ``main`` parses and calls ``args.func(args)``. Building the
parser imports nothing heavy: each ``run_...`` imports what its command needs.

- ``demo.py``: ``demo``
- ``bench.py``: the ``bench`` group and its speed benchmarks; ``bench_learn.py`` (learn, loop,
  actor-probe), ``bench_suites.py`` (task1-3, report, compare), ``bench_checks.py``
  (fidelity, fuzz, soak)
- ``car.py``: ``install-template``, ``uninstall-template``, ``createcar``
- ``detector.py``: ``calibrate-detector``
- ``hardware.py``: ``check-hardware``, ``step-test``
- ``movie.py``: ``movie``
- ``twin.py``: ``twin import-l2d``, ``twin fit``
- ``common.py``: the options and the printing several commands share

``train-imitation`` and ``broker-config`` register themselves the same way, from
``agents/imitation/cli.py`` and ``broker_config.py``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

from .. import broker_config
from ..agents.imitation import cli as imitation_cli
from ..sim.tracks import TrackError
from . import bench, car, demo, detector, hardware, movie, twin

if TYPE_CHECKING:
    from .common import Subparsers

__all__ = ["DESCRIPTION", "main"]

DESCRIPTION = ("donkey-l2d: learning to drive (L2D) on donkeycar cars: the demo, the benchmarks, "
               "car folders, detector calibration, hardware checks and the imitation baseline. "
               "Run donkey-l2d COMMAND --help for one command's options.")

# in the order ``donkey-l2d --help`` lists the commands
_COMMANDS: tuple[Callable[[Subparsers], object], ...] = (
    demo.add_parser, bench.add_parser, car.add_parser, detector.add_parser, hardware.add_parser,
    movie.add_parser, twin.add_parser, imitation_cli.add_parser, broker_config.add_parser)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="donkey-l2d", description=DESCRIPTION,
                                     allow_abbrev=False)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in _COMMANDS:
        add(sub)
    _describe(parser)
    return parser


def _describe(parser: argparse.ArgumentParser) -> None:
    """Each subcommand without a description gets its one-line help as one, so that
    ``donkey-l2d COMMAND --help`` says what COMMAND does."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                if not sub.description and (text := helps.get(name)):
                    sub.description = text.replace("%%", "%")
                _describe(sub)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    run: Callable[[argparse.Namespace], int] = args.func
    try:
        return run(args)
    except (TrackError, ValueError, PermissionError, RuntimeError) as e:
        print(f"donkey-l2d: error: {e}", file=sys.stderr)
        return 2
