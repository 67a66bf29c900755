"""mycar_example/ is a car folder exactly as `createcar --template l2d` makes it, set up for
the sim; it must not drift from the templates."""

import shutil
import subprocess
import sys
from importlib import resources
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[1] / "mycar_example"


def test_example_matches_the_templates():
    tpl = resources.files("donkey_l2d.templates")
    assert (EXAMPLE / "manage.py").read_text() == tpl.joinpath("l2d.py").read_text()
    assert (EXAMPLE / "config.py").read_text() == tpl.joinpath("cfg_l2d.py").read_text()
    assert "\nSIM = True\n" in (EXAMPLE / "myconfig.py").read_text()


def test_example_drives_the_sim_without_flags(tmp_path):
    car = tmp_path / "car"
    shutil.copytree(EXAMPLE, car)
    res = subprocess.run([sys.executable, "manage.py", "drive", "--model=random", "--episodes=1"],
                         cwd=car, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert len(list((car / "data").glob("episode-*"))) == 1
