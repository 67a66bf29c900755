"""mycar_example/ is a car folder exactly as `createcar --template l2d` makes it, set up for
the sim; it must not drift from the templates."""

import shutil
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "mycar_example"
#: the car's data folders: what a user drives or trains lands here (git ignores it)
DATA_DIRS = ("data", "logs", "models")


def _tracked_files(src: Path) -> list[str] | None:
    """Paths (relative to src) git tracks under src; None outside a git checkout."""
    try:
        res = subprocess.run(["git", "-C", str(src), "ls-files", "-z", "--", "."],
                             capture_output=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    files = [f for f in res.stdout.decode().split("\0") if f] if res.returncode == 0 else []
    return files or None


def copy_car_folder(src: Path, dst: Path) -> None:
    """Copy the car folder src to dst WITHOUT the user's data: in a git checkout only the
    tracked files, else everything but the contents of data/, logs/ and models/ (their
    .gitkeep excepted). A tub the user drove into mycar_example/data must not reach a test."""
    files = _tracked_files(src)
    if files is not None:
        for rel in files:
            if (src / rel).is_file():
                (dst / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src / rel, dst / rel)
        for d in DATA_DIRS:
            (dst / d).mkdir(parents=True, exist_ok=True)
        return

    def ignore(folder: str, names: list[str]) -> list[str]:
        if Path(folder).resolve().parent == src.resolve() and Path(folder).name in DATA_DIRS:
            return [n for n in names if n != ".gitkeep"]
        return [n for n in names if n == "__pycache__"]

    shutil.copytree(src, dst, ignore=ignore)
    for d in DATA_DIRS:
        (dst / d).mkdir(parents=True, exist_ok=True)


def test_example_matches_the_templates():
    tpl = resources.files("donkey_l2d.templates")
    assert (EXAMPLE / "manage.py").read_text() == tpl.joinpath("l2d.py").read_text()
    assert (EXAMPLE / "config.py").read_text() == tpl.joinpath("cfg_l2d.py").read_text()
    assert (EXAMPLE / "train.py").read_text() == tpl.joinpath("car_train.py").read_text()
    assert "\nSIM = True\n" in (EXAMPLE / "myconfig.py").read_text()


def test_example_drives_the_sim_without_flags(tmp_path):
    car = tmp_path / "car"
    copy_car_folder(EXAMPLE, car)
    assert not list((car / "data").glob("episode-*"))  # never the user's tubs
    res = subprocess.run([sys.executable, "manage.py", "drive", "--model=random", "--episodes=1"],
                         cwd=car, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert len(list((car / "data").glob("episode-*"))) == 1


def _fake_car(root: Path) -> Path:
    """A car folder with a stray tub, log and model, as after the README's drive."""
    car = root / "mycar"
    for d in DATA_DIRS:
        (car / d).mkdir(parents=True)
        (car / d / ".gitkeep").write_bytes(b"")
    (car / "manage.py").write_text("print('drive')\n")
    (car / "data" / "episode-0001").mkdir()
    (car / "data" / "episode-0001" / "catalog_0.catalog").write_text("{}\n")
    (car / "logs" / "drive.log").write_text("log\n")
    (car / "models" / "pilot.pt").write_bytes(b"weights")
    return car


def _copied(dst: Path) -> set[str]:
    return {p.relative_to(dst).as_posix() for p in dst.rglob("*") if p.is_file()}


def test_copy_leaves_out_a_stray_tub_outside_git(tmp_path):
    car = _fake_car(tmp_path)
    assert _tracked_files(car) is None  # tmp_path is no git checkout
    copy_car_folder(car, tmp_path / "copy")
    assert _copied(tmp_path / "copy") == {"manage.py", "data/.gitkeep", "logs/.gitkeep",
                                           "models/.gitkeep"}


def test_copy_takes_only_tracked_files_in_a_git_checkout(tmp_path):
    car = _fake_car(tmp_path)
    git = ["git", "-C", str(car), "-c", "core.hooksPath=/dev/null"]
    if subprocess.run([*git, "init", "-q"], capture_output=True).returncode != 0:
        pytest.skip("git is not available")
    # a throwaway repository in tmp_path: stage the template's files, not the user's data
    subprocess.run([*git, "add", "manage.py", "data/.gitkeep", "logs/.gitkeep",
                    "models/.gitkeep"], check=True, capture_output=True)
    (car / "untracked.txt").write_text("not in git\n")
    copy_car_folder(car, tmp_path / "copy")
    assert _copied(tmp_path / "copy") == {"manage.py", "data/.gitkeep", "logs/.gitkeep",
                                           "models/.gitkeep"}


def test_the_example_copy_is_the_tracked_files():
    """In this checkout, the copy of mycar_example is what git tracks, nothing the user made."""
    files = _tracked_files(EXAMPLE)
    if files is None:
        pytest.skip("not a git checkout")
    assert "manage.py" in files and not [f for f in files if f.startswith("data/episode")]
