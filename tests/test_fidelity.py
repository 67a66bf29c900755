"""`donkey-l2d bench fidelity`: the sim measured against the real car's frame and episodes."""

import contextlib
import io
import json
import math
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from donkey_l2d.bench import fidelity
from donkey_l2d.cli import main
from donkey_l2d.sim.tracks import load_track


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """One small bench run through the CLI (readable summary), shared by the checks below."""
    out = tmp_path_factory.mktemp("fidelity")
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        rc = main(["bench", "fidelity", "--looks", "clean", "--episodes", "2", "--out", str(out)])
    return rc, text.getvalue(), out, json.loads((out / "fidelity.json").read_text())


def test_real_frame_reads_as_the_facts_say(small_run):
    rc, _, _, result = small_run
    assert rc == 0
    real = result["real"]["frame"]
    assert real["shape"] == [120, 160, 3]
    assert 44 <= real["wall_floor_row"] <= 52  # facts: baseboard at rows 46-50
    assert real["strip_dark_fraction"] > 0.9  # facts: 97 % dark on the sheet
    top, floor = real["mean_rgb"]["top_40"], real["mean_rgb"]["bottom_20"]
    assert min(top) > 150 and max(floor) < 80  # white wall above, black sheet below
    medians = {t: e["median"] for t, e in result["real"]["episode_steps"].items()}
    assert medians == {"Track 1": 52, "Track 2": 80, "Track 3": 87}


def test_clean_look_frame_and_episodes(small_run):
    _, _, _, result = small_run
    look = result["per_look"]["clean"]
    assert look["frame"]["shape"] == [120, 160, 3]
    assert len(look["frame"]["row_profile"]) == 120
    assert 0.0 < look["profile_rms_dn"] < 255.0
    assert abs(look["pose"]["lateral_m"]) <= 0.2  # on the 0.4 m band
    assert look["pose"]["wall_distance_constant"] is True  # clean: wall at infinity
    assert 0.0 <= look["frame"]["strip_dark_fraction"] <= 1.0
    for name, e in look["episode_steps"].items():
        assert e["n"] == 2 and len(e["steps"]) == 2, name
        assert all(0 < s < 1000 for s in e["steps"]), (name, e["steps"])
        assert e["end_reasons"] == {"disengaged": 2}, (name, e)  # random steering leaves
        assert e["ratio_median"] == pytest.approx(e["median"] / e["real_median"], abs=1e-3)


def test_responses_compare_with_the_calibration(small_run):
    _, _, _, result = small_run
    speed = result["speed_response"]
    for key, real in speed["real"].items():
        assert speed["sim"][key] is not None and math.isfinite(speed["sim"][key]), key
        assert real > 0, key
    assert speed["sim"]["steps_to_first_motion"] < speed["sim"]["steps_to_50pct"] \
        < speed["sim"]["steps_to_90pct"]
    steer = result["steering_response"]
    assert len(steer["static_map_1pm"]) == 9
    assert steer["static_map_1pm"]["-1.00"]["sim"] > 1.5  # full lock left: ~2 1/m
    assert steer["static_map_1pm"]["+1.00"]["sim"] < -1.5


def test_summary_and_png(small_run):
    _, text, out, result = small_run
    assert "look clean:" in text and "Track 1" in text and str(out / "fidelity.png") in text
    png = out / "fidelity.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 400 and img.shape[1] > 800
    assert float(img.std()) > 10  # frames and plots, not a blank canvas
    assert result["files"]["png"] == str(png)


def test_json_flag_prints_the_result(tmp_path, capsys):
    assert main(["bench", "fidelity", "--looks", "clean", "--episodes", "1", "--out",
                 str(tmp_path), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["looks"] == ["clean"] and printed["episodes"] == 1
    assert printed["per_look"]["clean"]["episode_steps"]["Track 3"]["n"] == 1


def test_unknown_look_is_one_clear_error(tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["bench", "fidelity", "--looks", "clean,marble", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    (line,) = err.strip().splitlines()
    assert "--looks" in line and "'marble'" in line and "clean" in line
    assert not out.exists()  # refused before any work


class _RampWall:
    """A wall 1-2.5 m ahead, farther with x: somewhere on the track it is 1.75 m ahead."""

    def __init__(self, track):
        self.x0, _, self.x1, _ = track.bounds()

    def wall_distance(self, x, y, heading):
        return 1.0 + 1.5 * (x - self.x0) / (self.x1 - self.x0)


def test_pose_search_matches_the_real_wall_distance():
    track = load_track("1")
    world = SimpleNamespace(track=track, renderer=_RampWall(track))
    pose = fidelity.comparable_pose({"1": world})
    assert pose["wall_distance_constant"] is False
    assert pose["wall_distance_m"] == pytest.approx(fidelity.TARGET_WALL_M, abs=0.01)
    assert pose["lateral_m"] == 0.0  # the centerline, when it matches within a centimetre
    along = track.point_at(pose["s_m"])
    assert (pose["x"], pose["y"]) == pytest.approx((along.x, along.y), abs=1e-3)
    assert pose["heading"] == pytest.approx(along.heading, abs=1e-3)


def test_wall_floor_row_is_the_first_big_drop_not_the_largest():
    """The real frame's layout: the sheet's edge below the baseboard drops more than it."""
    profile = np.linspace(200.0, 185.0, 120)  # the wall's gentle gradient
    profile[46:] -= 25.0  # baseboard
    profile[57:] -= 60.0  # sheet edge: the larger drop
    rows = fidelity.edge_rows(profile)
    assert abs(rows["largest_drop_row"] - 57) <= 1  # a step blurs over 3 smoothed rows
    assert abs(rows["wall_floor_row"] - 46) <= 1
    assert fidelity.edge_rows(np.full(120, 128.0))["wall_floor_row"] is None  # no edge
