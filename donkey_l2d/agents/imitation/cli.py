"""``donkey-l2d train-imitation``, registered as each command in ``donkey_l2d/cli/`` is:

    sub = parser.add_subparsers(...)
    imitation_cli.add_parser(sub)              # adds "train-imitation", func=run
    ...
    return args.func(args)                     # run(args) for "train-imitation"

Training imports torch, tqdm and matplotlib: ``run`` imports them, ``add_parser`` does not,
so building the parser stays cheap for every other command.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ...tasks import TASKS
from . import WEIGHTS_FILE
from .config import ImitationConfig

COMMAND = "train-imitation"
DEFAULT_OUT = "models/imitation.l2dw"


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]
               ) -> argparse.ArgumentParser:
    d = ImitationConfig()
    p = subparsers.add_parser(
        COMMAND, allow_abbrev=False,
        help="train the imitation baseline (donkeycar's categorical CNN) on tubs",
        description="Clone the driving in donkeycar tubs (l2d episodes, e.g. of the sim "
        "expert, or a person's driving with donkeycar's own templates) into the car's "
        "'imitation' model; then: python manage.py drive --model imitation")
    p.add_argument("tubs", nargs="+", help="tub folders, or folders of tubs (a car's data/)")
    p.add_argument("--out", default=DEFAULT_OUT,
                   help=f"the weights file to write, beside it .png and .json "
                   f"(default: {DEFAULT_OUT}, where --model imitation looks in a car folder)")
    p.add_argument("--task", default=d.task, choices=sorted(TASKS),
                   help="speed: learn steering + speed set-point (Task 3); steer: steering only")
    p.add_argument("--epochs", type=int, default=d.epochs, help="most epochs (early stopping)")
    p.add_argument("--batch", type=int, default=d.batch, help="records per gradient step")
    p.add_argument("--lr", type=float, default=d.lr, help="Adam learning rate")
    p.add_argument("--seed", type=int, default=d.seed,
                   help=f"random seed: split and initial weights (default {d.seed})")
    p.set_defaults(func=run)
    return p


def main_car(cfg: Any, car_dir: str, tubs: str | None, model: str | None) -> int:
    """``manage.py train`` and the car's ``train.py``, donkeycar's train command for an l2d
    car: its tubs (default ``data/``), its task (``L2D_TASK``), into the file ``--model
    imitation`` loads (default ``models/imitation.l2dw``); other options default."""
    from ...config import L2DSettings

    s = L2DSettings.from_cfg(cfg)
    car = Path(car_dir)
    d = ImitationConfig()
    paths = [t.strip() for t in tubs.split(",") if t.strip()] if tubs else [str(car / "data")]
    out = model or str(car / s.MODELS_PATH / WEIGHTS_FILE)
    return run(argparse.Namespace(tubs=paths, out=out, task=s.L2D_TASK, epochs=d.epochs,
                                  batch=d.batch, lr=d.lr, seed=d.seed))


def run(args: argparse.Namespace) -> int:
    """Train, print where everything went; 2 and one line on stderr for a ValueError."""
    from .train import train_imitation

    try:
        s = train_imitation([Path(t) for t in args.tubs], Path(args.out), task=args.task,
                            epochs=args.epochs, batch=args.batch, lr=args.lr, seed=args.seed)
    except ValueError as e:
        print(f"donkey-l2d {COMMAND}: error: {e}", file=sys.stderr)
        return 2
    b = s["best"]
    models = ", ".join(f"{m} {n}" for m, n in sorted(s["tub_models"].items()))
    print(f"trained on {s['train_records']} records ({s['val_records']} held out) of "
          f"{len(s['tubs'])} tub(s) (driven by: {models}); best epoch "
          f"{s['best_epoch']}/{len(s['history'])}: val loss {b['val/loss']:.3f}, "
          f"steering acc {b['val/steering_acc']:.3f}"
          + (f", speed acc {b['val/speed_acc']:.3f}" if args.task == "speed" else "")
          + f"; {s['train_s']:.0f} s")
    print(f"weights {s['weights']}, curves {s['curves']}, summary "
          f"{Path(s['weights']).with_suffix('.json')}")
    print("drive it: python manage.py drive --model imitation (in the car folder whose "
          "models/ holds it) or --model <file>.l2dw")
    return 0
