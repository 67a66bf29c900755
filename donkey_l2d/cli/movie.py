"""``donkey-l2d movie``: a tub as an MP4 (donkey makemovie without TensorFlow)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .common import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("movie", allow_abbrev=False,
                       help="a tub as an MP4 with the commanded and the policy's steering, "
                       "throttle, speed and return drawn on (donkey makemovie without "
                       "TensorFlow)")
    p.add_argument("--tub", required=True, help="the tub folder, e.g. data/episode-<time>-<id>")
    p.add_argument("--out", default=None,
                   help="the MP4 to write (default: <tub name>.mp4 in this folder)")
    p.add_argument("--scale", type=int, default=4, help="frame enlargement (default 4)")
    p.add_argument("--start", type=int, default=0, help="first record (default 0)")
    p.add_argument("--end", type=int, default=None, help="record to stop before (default: all)")
    p.add_argument("--fps", type=float, default=20.0, help="frames per second (the car's 20 Hz)")
    p.set_defaults(func=run_movie)


def run_movie(args: argparse.Namespace) -> int:
    from ..movie import make_movie

    r = make_movie(args.tub, args.out, scale=args.scale, start=args.start, end=args.end,
                   fps=args.fps)
    print(f"movie: {r['out']} ({r['frames']} frames, {r['seconds']} s)")
    return 0
