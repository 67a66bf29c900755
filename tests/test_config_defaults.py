"""The car's config.py template and the example car folder say what each L2D setting's default
is, and L2DSettings is what the code uses when config.py leaves one out: they must agree, or
a user reading config.py is told one thing while a car that lacks the line does another."""

import inspect
import os
import runpy
from dataclasses import fields
from pathlib import Path
from typing import Any

import pytest

from donkey_l2d.config import L2DSettings
from donkey_l2d.parts.disengagement import DisengagementDetector
from donkey_l2d.parts.episode import EpisodeManager, MotionGuard
from donkey_l2d.parts.pilot import PilotPart

ROOT = Path(__file__).resolve().parents[1]
TEMPLATE = ROOT / "templates" / "cfg_l2d.py"
EXAMPLE = ROOT / "mycar_example" / "config.py"
DEFAULTS = {f.name: f.default for f in fields(L2DSettings)}
#: folders a config.py writes under the car folder; L2DSettings has them relative to it
CAR_FOLDERS = ("DATA_PATH", "MODELS_PATH")
#: where the config.py lies, not a setting
LOCATION = ("CAR_PATH", "PACKAGE_PATH")


def read_config(path: Path) -> dict[str, Any]:
    """The settings of a config.py: its upper-case names after executing it, as donkeycar's
    Config.from_pyfile reads them."""
    return {k: v for k, v in runpy.run_path(str(path)).items() if k.isupper()}


def _same(value: Any, default: Any) -> bool:
    """``==``, except that a bool matches only a bool (``True == 1`` would hide a typo)."""
    return value == default and isinstance(value, bool) == isinstance(default, bool)


@pytest.mark.parametrize("path", [TEMPLATE, EXAMPLE], ids=["template", "mycar_example"])
def test_each_l2d_setting_is_its_default(path):
    settings = read_config(path)
    folder = os.path.dirname(os.path.realpath(path))
    wrong = []
    for name, value in settings.items():
        if name not in DEFAULTS:
            continue  # donkeycar's own setting (camera, actuators, joystick, encoder)
        default = DEFAULTS[name]
        if name in CAR_FOLDERS:
            default = os.path.join(folder, default)
        if not _same(value, default):
            wrong.append(f"{name} = {value!r} (L2DSettings: {default!r})")
    assert wrong == [], f"{path.name}: " + "; ".join(wrong)
    assert set(DEFAULTS) <= set(settings), f"{path.name} does not document " \
        f"{sorted(set(DEFAULTS) - set(settings))}"


def test_the_example_holds_the_template_settings():
    template, example = read_config(TEMPLATE), read_config(EXAMPLE)
    assert sorted(example) == sorted(template)
    skip = (*LOCATION, *CAR_FOLDERS)
    differ = [k for k in template if k not in skip and not _same(example[k], template[k])]
    assert differ == []


@pytest.mark.parametrize("part, param, setting", [
    (EpisodeManager, "max_steps", "L2D_MAX_EPISODE_STEPS"),
    (EpisodeManager, "warmup_steps", "L2D_WARMUP_STEPS"),
    (EpisodeManager, "odometry_lost_steps", "L2D_ODOMETRY_LOST_STEPS"),
    (EpisodeManager, "not_moving_steps", "L2D_NOT_MOVING_STEPS"),
    (EpisodeManager, "reset_s", "SIM_RESET_S"),
    (EpisodeManager, "min_dark_fraction", "DETECTOR_MIN_DARK_FRACTION"),
    (MotionGuard, "lost_steps", "L2D_ODOMETRY_LOST_STEPS"),
    (MotionGuard, "still_steps", "L2D_NOT_MOVING_STEPS"),
    (PilotPart, "probation_steps", "L2D_PROBATION_STEPS"),
    (DisengagementDetector, "dark_level", "DETECTOR_DARK_LEVEL"),
    (DisengagementDetector, "min_dark_fraction", "DETECTOR_MIN_DARK_FRACTION"),
    (DisengagementDetector, "debounce", "DETECTOR_DEBOUNCE"),
])
def test_a_part_built_without_a_setting_has_the_cars_default(part, param, setting):
    """Tests, benchmarks and the env build parts by hand: they must get what a car gets."""
    assert inspect.signature(part).parameters[param].default == DEFAULTS[setting]


def test_the_detectors_region_is_the_cars_default():
    assert inspect.signature(DisengagementDetector).parameters["roi"].default == (
        DEFAULTS["DETECTOR_ROWS"], DEFAULTS["DETECTOR_SIDE_MARGIN"])
