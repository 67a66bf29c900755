#!/usr/bin/env python3
"""
An L2D car: learns to drive with reinforcement learning (donkey-l2d).

Usage:
    manage.py drive [--model=<name|file>] [--sim] [--track=<track>] [--episodes=<n>] [--broker=<url>] [--myconfig=<file>] [--manual]
    manage.py train [--tubs=<tubs>] [--model=<file>] [--myconfig=<file>]
    manage.py (-h | --help)

Options:
    -h --help              Show this screen.
    --model=<name|file>    The policy to drive with: random, expert (sim only), or an agent
                           name / weights file. Default: L2D_MODEL in config.py/myconfig.py.
    --sim                  Drive the embedded simulator instead of the real car (also: SIM = True).
    --track=<track>        Sim track: 1, 2, 3, random:<seed> or file:<twin.json>. Default: SIM_TRACK.
    --episodes=<n>         Stop cleanly after n episodes. Default: run until Ctrl-C.
    --broker=<url>         The trainer's MQTT broker, mqtt://host:port or mqtts://host:port.
                           Default: L2D_BROKER_URL. Credentials come from myconfig.py only.
    --myconfig=<file>      Settings that override config.py [default: myconfig.py].
    --tubs=<tubs>          train: comma-separated tubs, or folders of tubs. Default: data/
    --manual               Drive by hand from the web controller (or the joystick), throttle
                           capped at PD_MAX_THROTTLE, recording a tub per session in
                           data/manual-<time> (for calibrate-detector); with --sim, the sim.

train: the imitation pilot (a CNN like donkeycar's categorical pilot, no TensorFlow) on the
tubs, for the car's task (L2D_TASK); --model is the file to write, default
models/imitation.l2dw, which `drive --model imitation` loads. (train.py does the same.)

The wiring lives in the donkey-l2d package (donkey_l2d.vehicle, .manual_drive), so upgrading
the plugin upgrades this car; this file only parses the command line.
"""
import os
import sys

from docopt import docopt

from donkey_l2d._donkeycar import load_car_config
from donkey_l2d.carfolder import replace_donkeycar_train_py
from donkey_l2d.manual_drive import main_manual
from donkey_l2d.vehicle import main_drive

if __name__ == "__main__":
    args = docopt(__doc__)
    car_dir = os.path.dirname(os.path.abspath(__file__))
    cfg = load_car_config(car_dir, args["--myconfig"])
    replace_donkeycar_train_py(car_dir)
    if args["train"]:
        from donkey_l2d.agents.imitation.cli import main_car

        sys.exit(main_car(cfg, car_dir, args["--tubs"], args["--model"]))
    if args["drive"]:
        sys.exit(main_manual(cfg, args) if args["--manual"] else main_drive(cfg, args))
