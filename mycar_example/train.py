#!/usr/bin/env python3
"""
Train this car's imitation pilot on its tubs: donkey-l2d's train.py, in place of donkeycar's
(whose Keras pilots need TensorFlow, which an L2D car does without). The same as
`python manage.py train`.

Usage:
    train.py [--tubs=<tubs>] [--model=<file>] [--myconfig=<file>]
    train.py (-h | --help)

Options:
    -h --help          Show this screen.
    --tubs=<tubs>      Comma-separated tubs, or folders of tubs. Default: data/
    --model=<file>     The weights file to write. Default: models/imitation.l2dw, which
                       `python manage.py drive --model imitation` loads.
    --myconfig=<file>  Settings that override config.py [default: myconfig.py].

The pilot is a CNN like donkeycar's categorical one, trained for the car's task (L2D_TASK):
steering, or steering and speed. Options beyond these: donkey-l2d train-imitation --help.
"""
import os
import sys

from docopt import docopt

from donkey_l2d._donkeycar import load_car_config
from donkey_l2d.agents.imitation.cli import main_car

if __name__ == "__main__":
    args = docopt(__doc__)
    car_dir = os.path.dirname(os.path.abspath(__file__))
    cfg = load_car_config(car_dir, args["--myconfig"])
    sys.exit(main_car(cfg, car_dir, args["--tubs"], args["--model"]))
