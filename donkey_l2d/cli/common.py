"""What several commands share: the options they spell alike and how they print a result."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from typing import TypeAlias

    # what ``parser.add_subparsers()`` returns: each command module's ``add_parser`` adds to it
    Subparsers: TypeAlias = argparse._SubParsersAction[argparse.ArgumentParser]


def comma_list(text: str) -> list[str]:
    """``"1, 2,,3"`` -> ``["1", "2", "3"]``: a comma-separated option's items, blanks dropped."""
    return [s.strip() for s in text.split(",") if s.strip()]


def stop_stuck_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stop-stuck", type=int, default=None, metavar="N",
                   help="stop a run once N of its episodes in a row ended at one spot (within "
                   "10 steps and 0.25 m: trainer/stuck.py); it counts as reaching no full "
                   "episode (default: drive on to the budget)")


def set_arg(p: argparse.ArgumentParser) -> None:
    from ..agents.base import SET_HELP

    p.add_argument("--set", action="append", default=None, metavar="FIELD=VALUE", help=SET_HELP)


def threads_arg(p: argparse.ArgumentParser) -> None:
    from ..torch_threads import describe_default

    p.add_argument("--threads", type=int, default=None, metavar="N", help=describe_default())


def print_result(result: dict[str, Any], as_json: bool) -> int:
    """One JSON object, or one ``key: value`` line per item; exit code 0."""
    if as_json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>16}: {v}")
    return 0
