"""``donkey-l2d movie``: an episode tub as an MP4, one video frame per record."""

import cv2
import pytest

from donkey_l2d import cli
from donkey_l2d.movie import HUD_H, make_movie
from donkey_l2d.vehicle import drive


class _Cfg:
    SIM = True
    SIM_TRACK = "1"


@pytest.fixture(scope="module")
def tub(tmp_path_factory):
    car = tmp_path_factory.mktemp("car")
    (tub,) = drive(_Cfg(), model="random", episodes=1, car_path=car, quiet=True).tubs
    return tub


def _video(path):
    cap = cv2.VideoCapture(str(path))
    frames, shape = 0, None
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames, shape = frames + 1, frame.shape
    cap.release()
    return frames, shape


def test_one_video_frame_per_record(tub, tmp_path):
    records = sum(1 for _ in open(next(tub.glob("*.catalog"))))
    out = tmp_path / "ep.mp4"
    r = make_movie(tub, out, scale=2, progress=False)
    assert r["frames"] == records and _video(out) == (records, (240 + HUD_H, 320, 3))


def test_a_range_and_the_command_line(tub, tmp_path, capsys):
    out = tmp_path / "part.mp4"
    assert cli.main(["movie", "--tub", str(tub), "--out", str(out), "--start", "2",
                     "--end", "7", "--scale", "1"]) == 0
    assert f"movie: {out} (5 frames, 0.25 s)" in capsys.readouterr().out
    assert _video(out)[0] == 5


@pytest.mark.parametrize("args, message", [
    (["--start", "5", "--end", "5"], "0 <= --start < --end"),
    (["--scale", "0"], "--scale must be >= 1"),
])
def test_bad_numbers_are_one_line(tub, tmp_path, capsys, args, message):
    assert cli.main(["movie", "--tub", str(tub), "--out", str(tmp_path / "x.mp4"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_not_a_tub_names_the_option(tmp_path, capsys):
    assert cli.main(["movie", "--tub", str(tmp_path)]) == 2
    assert "--tub" in capsys.readouterr().err
