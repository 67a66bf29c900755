"""A non-editable install works: the wheel carries the track and calibration data."""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_installs_and_runs_outside_the_source_tree(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                    "--no-build-isolation", "-w", str(wheels), str(ROOT)], check=True)
    (wheel,) = wheels.glob("donkey_l2d-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "donkey_l2d/sim/data/l2d_tracks.json" in names
    assert "donkey_l2d/sim/data/car_calibration.json" in names
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "donkey-l2d = donkey_l2d.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()

    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                    str(target), str(wheel)], check=True)
    env = {**os.environ, "PYTHONPATH": str(target)}
    code = ("import donkey_l2d, sys; from donkey_l2d.sim.world import SimWorld; "
            "w = SimWorld(); w.step(0.1, 0.2); "
            "assert donkey_l2d.__file__.startswith(sys.argv[1]), donkey_l2d.__file__; "
            "print(w.track.name, round(w.track.length, 2))")
    out = subprocess.run([sys.executable, "-c", code, str(target)], cwd=tmp_path, env=env,
                         check=True, capture_output=True, text=True).stdout
    assert out.strip() == "Track 1 5.99"


def test_no_extra_installs_a_pyrealsense2_without_t265_support():
    """PyPI's pyrealsense2 starts at 2.54, which dropped the T265: an extra naming it would
    install a binding that cannot open the car's odometry (the README says how to build)."""
    import configparser

    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    extras = cfg["options.extras_require"]
    assert not [name for name in extras if "pyrealsense2" in extras[name]]
    assert "Adafruit_PCA9685" in extras["pi"]


def test_every_package_under_donkey_l2d_and_the_templates_are_installed(monkeypatch):
    """A new subpackage ships without being listed anywhere (setup.py's find_packages); the
    top-level templates/ folder ships as donkey_l2d.templates (carfolder reads it there)."""
    import configparser
    import runpy

    import setuptools

    calls = []
    monkeypatch.setattr(setuptools, "setup", lambda **kwargs: calls.append(kwargs))
    monkeypatch.chdir(ROOT)
    runpy.run_path(str(ROOT / "setup.py"))
    (kwargs,) = calls
    found = {".".join(p.parent.relative_to(ROOT).parts)
             for p in (ROOT / "donkey_l2d").rglob("__init__.py")}
    assert {"donkey_l2d", "donkey_l2d.agents.imitation", "donkey_l2d.protocol"} <= found
    assert sorted(kwargs["packages"]) == sorted([*found, "donkey_l2d.templates"])
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    assert "donkey_l2d.templates = templates" in cfg["options"]["package_dir"]
    assert (ROOT / "templates" / "__init__.py").is_file()
