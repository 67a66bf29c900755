"""``donkey-l2d bench compare``: the real car beside one results folder per sim look, from tiny
fake results folders shaped like the suites' run JSONs (results/task*/runs/*.json, trimmed)."""

import json
from pathlib import Path

import numpy as np
import pytest

from donkey_l2d import cli
from donkey_l2d.bench.compare import compare, parse_looks, render_compare, write_compare


def _write(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def t1_run(out: Path, agent: str, track: str, seed: int, steps: int | None,
           episodes: int = 5, look: str | None = None, max_steps: int = 6000) -> None:
    """A Task 1 run JSON (steps None: no full episode within max_steps)."""
    reached = steps is not None
    driven = steps + 1000 if reached else max_steps
    result = {"seed": seed, "episodes": episodes + reached, "driving_steps": driven,
              "steps_to_first_full": steps,
              "episodes_to_first_full": episodes if reached else None,
              "disengagements_to_first_full": episodes if reached else None,
              "returns": [50.0] * episodes + ([1000.0] if reached else []),
              "cumulative_steps": ([*range(1, episodes), steps or driven, driven] if reached
                                   else [*range(1, episodes), driven]),
              "wall_s": 1.0}
    run = {"bench": "task1", "agent": agent, "track": track, "seed": seed,
           "max_steps": max_steps, "budget_min": None, "preset": None, "result": result}
    if look is not None:  # the clean runs in results/ were written before the "look" key
        run["look"] = look
    _write(out / "task1" / "runs" / f"{agent}-track{track}-seed{seed}.json", run)


def t2_run(out: Path, agent: str, train: str, seed: int, pct: dict[str, float]) -> None:
    tracks = {t: {"track": t, "return_pct": [p], "mean_pct": p, "std_pct": 0.0}
              for t, p in pct.items()}
    _write(out / "task2" / "runs" / f"{agent}-track{train}-seed{seed}.json",
           {"bench": "task2", "agent": agent, "train_track": train, "seed": seed,
            "episodes": 1, "extra_episodes": 0, "trained": True, "tracks": tracks})


def t3_run(out: Path, driver: str, lap: float | None) -> None:
    name = driver if driver in ("expert", "imitation") else f"{driver}-track1-seed0"
    laps = [] if lap is None else [lap] * 5
    _write(out / "task3" / "runs" / f"{name}.json",
           {"bench": "task3", "name": name, "track": "1", "laps": 5, "driver": driver,
            "laps_result": {"track": "1", "flying_laps": len(laps), "lap_times_s": laps,
                            "mean_lap_s": lap}})


def _row(result: dict, metric: str, agent: str, track: str) -> dict:
    (row,) = [r for r in result["task1"]
              if (r["metric"], r["agent"], r["track"]) == (metric, agent, track)]
    return row


def _check(result: dict, start: str) -> dict:
    (row,) = [c for c in result["checks"] if c["claim"].startswith(start)]
    return row


@pytest.fixture
def two_looks(tmp_path):
    """clean: dreamer T1 with 3 seeds (one never got there); room: its first seed only,
    mid-run (a claim lock and a half-written temp file beside it)."""
    clean, room = tmp_path / "results", tmp_path / "results" / "room"
    for seed, steps in ((0, 424), (1, None), (2, 548)):
        t1_run(clean, "dreamer", "1", seed, steps, episodes=7)
    t1_run(room, "dreamer", "1", 0, 896, episodes=9, look="room")
    runs = room / "task1" / "runs"
    (runs / "dreamer-track1-seed1.json.lock").write_text("12345")
    (runs / ".dreamer-track1-seed2.json.tmp-1").write_text("{")
    return {"room": room, "clean": clean}


def test_task1_cells_real_car_beside_each_look(two_looks):
    result = compare(two_looks)
    steps = _row(result, "steps", "dreamer", "1")
    assert steps["real"]["text"] == "0.9k (0.5k-1.7k; 5 runs)"
    room, clean = steps["looks"]["room"], steps["looks"]["clean"]
    assert room["text"] == "896 (896, -, -; 1 of 3 seeds)"
    assert (room["seeds_done"], room["seeds"]) == (1, 3)
    assert room["ratio"] == "1.00×"  # 896 / 900
    assert clean["text"] == "486 (424, >6000, 548; 3 of 3 seeds)"  # median of the two there
    assert clean["ratio"] == "0.54×"
    eps = _row(result, "episodes", "dreamer", "1")
    assert eps["looks"]["room"]["text"] == "9 (9, -, -; 1 of 3 seeds)"
    assert eps["looks"]["clean"]["text"] == "7 (7, never, 7; 3 of 3 seeds)"
    assert eps["real"]["text"] == "9-20 (all tracks)" and eps["looks"]["room"]["ratio"] == \
        "0.45-1.00×"
    # a cell this look has no run of yet, and one the real car never drove
    assert _row(result, "steps", "dreamer", "2")["looks"]["room"]["text"] == \
        "- (0 of 3 seeds)"
    assert _row(result, "steps", "sac-pixels", "1")["real"]["text"] == "not run on the real car"


def test_the_page_says_which_look_each_folder_is(two_looks):
    page = render_compare(compare(two_looks))
    assert "**room** = `" in page and "sim look room (1 runs)" in page
    assert "sim look clean (3 runs)" in page  # no "look" key: the clean look
    assert "| dreamer | T1 | 0.9k (0.5k-1.7k; 5 runs) | 896 (896, -, -; 1 of 3 seeds) | 1.00× |" \
        in page


def test_the_page_says_which_commit_made_each_agents_runs(tmp_path):
    """An agent rerun after a change sits beside older runs: the header names both commits."""
    room = tmp_path / "room"
    t1_run(room, "dreamer", "1", 0, 700, look="room")
    t1_run(room, "sac", "1", 0, 1500, look="room")
    t3_run(room, "expert", 5.5)
    for name, commit in (("dreamer-track1-seed0", "73e0084aa"), ("sac-track1-seed0", "8f57cd1bb")):
        path = room / "task1" / "runs" / f"{name}.json"
        run = json.loads(path.read_text())
        run["meta"] = {"git": {"commit": commit, "dirty": False}}
        path.write_text(json.dumps(run))
    result = compare({"room": room})
    assert result["sources"]["room"]["commits"] == {
        "dreamer": ["73e0084"], "expert": ["unknown"], "sac": ["8f57cd1"]}
    assert "(commits: dreamer at 73e0084, expert at unknown, sac at 8f57cd1)" in \
        render_compare(result)


def test_compare_only_reads_the_results_folders(two_looks):
    """A benchmark may be filling a results folder: aggregating must not write into it."""
    before = sorted(p for f in two_looks.values() for p in f.rglob("*"))
    compare(two_looks)
    assert sorted(p for f in two_looks.values() for p in f.rglob("*")) == before


def test_an_ordering_is_yes_in_one_look_no_in_another_not_yet_in_a_partial_one(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for track, steps in (("1", 100), ("2", 200), ("3", 300)):
        t1_run(a, "dreamer", track, 0, steps)
        t1_run(b, "dreamer", track, 0, 400 - steps)
    t1_run(c, "dreamer", "1", 0, 100)
    t1_run(c, "dreamer", "2", 0, 200)
    check = _check(compare({"a": a, "b": b, "c": c}), "Task 1: Track 1 is the easiest")
    assert check["real"].startswith("yes")  # 0.9k < 1.5k, 1.7k
    assert check["looks"]["a"] == "yes (T1 100, T2 200, T3 300)"
    assert check["looks"]["b"] == "no (T1 300, T2 200, T3 100)"
    assert check["looks"]["c"].startswith("not yet (so far yes")
    t1_only = tmp_path / "t1_only"
    t1_run(t1_only, "dreamer", "1", 0, 100)  # nothing to compare Track 1 with yet
    check = _check(compare({"t1_only": t1_only}), "Task 1: Track 1 is the easiest")
    assert check["looks"]["t1_only"] == "not yet (so far dreamer T1 100)"


def test_task2_and_task3_orderings_and_not_run(tmp_path):
    good, bad = tmp_path / "good", tmp_path / "bad"
    for agent in ("sac", "dreamer"):
        for train in ("1", "2", "3"):
            t2_run(good, agent, train, 0, {t: 100.0 if t == train else 30.0 for t in "123"})
            t2_run(bad, agent, train, 0, {t: 100.0 if t == train else 80.0 for t in "123"})
    for driver, lap in (("expert", 5.8), ("imitation", 6.6), ("sac", 4.9), ("dreamer", 5.5)):
        t3_run(good, driver, lap)
    result = compare({"good": good, "bad": bad})
    fails = _check(result, "Task 2: a policy trained on one track fails")
    assert fails["looks"]["good"].startswith("yes") and fails["looks"]["bad"].startswith("no")
    fastest = _check(result, "Task 3: SAC+VAE is fastest")
    assert fastest["looks"]["good"].startswith("yes (sac 4.90 < dreamer 5.50")
    assert fastest["looks"]["bad"] == "not run"
    assert {r["looks"]["bad"] for r in result["task3"]} == {"not run"}
    assert {r["looks"]["good"]["text"] for r in result["task1"]} == {"not run"}  # no Task 1
    assert _check(result, "Task 1: Dreamer needs fewer")["looks"]["good"] == "not run"


def test_missing_tasks_are_not_run_never_a_traceback(two_looks, tmp_path):
    (two_looks["clean"] / "task3" / "runs").mkdir(parents=True)
    (two_looks["clean"] / "task3" / "runs" / "expert.json").write_text("{")  # damaged
    empty = tmp_path / "empty"
    empty.mkdir()
    result = compare(two_looks | {"empty": empty})
    assert {r["looks"]["room"] for r in result["task2"]} == {"not run"}
    assert {r["looks"]["room"] for r in result["task3"]} == {"not run"}
    assert {r["looks"]["clean"] for r in result["task3"]} == {"not run"}
    assert any("task3: unreadable" in n for n in result["sources"]["clean"]["notes"])
    assert {c["looks"]["empty"] for c in result["checks"]} == {"not run"}
    page = render_compare(result)
    assert "Task 2" in page and "sim look no runs yet" in page


def test_the_real_column_holds_every_paper_ordering(tmp_path):
    (tmp_path / "none").mkdir()
    result = compare({"none": tmp_path / "none"})
    assert all(c["real"].startswith("yes") for c in result["checks"])


def test_cli_writes_the_page_and_the_json(two_looks, tmp_path, capsys):
    out = tmp_path / "out" / "COMPARE.md"
    spec = f"room={two_looks['room']},clean={two_looks['clean']}"
    assert cli.main(["bench", "compare", "--looks", spec, "--out", str(out), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert list(got["sources"]) == ["room", "clean"] and got["out"] == str(out)
    assert "896 (896, -, -; 1 of 3 seeds)" in out.read_text()


@pytest.mark.parametrize("spec, says", [("results/room", "label=folder"),
                                        ("room=", "label=folder"),
                                        ("room={missing}", "is not a folder"),
                                        ("a={here},a={here}", "used twice")])
def test_cli_bad_looks_is_one_line_and_exit_2(spec, says, tmp_path, capsys):
    spec = spec.format(missing=tmp_path / "nope", here=tmp_path)
    out = tmp_path / "COMPARE.md"
    assert cli.main(["bench", "compare", "--looks", spec, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert err.startswith("donkey-l2d: error: --looks ") and says in err
    assert not out.exists()


def test_parse_looks_keeps_the_order(tmp_path):
    assert parse_looks(f"room={tmp_path}, clean={tmp_path}") == {"room": tmp_path,
                                                                  "clean": tmp_path}


def test_write_compare_returns_where_it_wrote(two_looks, tmp_path):
    got = write_compare(two_looks, tmp_path / "c.md")
    assert got["out"] == str(tmp_path / "c.md") and (tmp_path / "c.md").read_text().startswith(
        "# L2D: the real car")


def _curve_run(out: Path, agent: str, track: str, seed: int, lengths: list[int]) -> None:
    """A Task 1 run whose episodes lasted ``lengths`` steps, the last one full."""
    cum = list(np.cumsum(lengths).tolist())
    _write(out / "task1" / "runs" / f"{agent}-track{track}-seed{seed}.json",
           {"bench": "task1", "agent": agent, "track": track, "seed": seed, "look": "room",
            "max_steps": 6000, "budget_min": None, "preset": None,
            "result": {"seed": seed, "episodes": len(lengths), "driving_steps": cum[-1],
                       "steps_to_first_full": cum[-2], "episodes_to_first_full": len(lengths) - 1,
                       "disengagements_to_first_full": len(lengths) - 1,
                       "returns": [float(n) for n in lengths[:-1]] + [1000.0],
                       "cumulative_steps": cum, "wall_s": 1.0}})


def test_the_shape_of_learning_tells_gradual_runs_from_jumps(tmp_path):
    gradual, jump = tmp_path / "gradual", tmp_path / "jump"
    for agent in ("dreamer", "sac"):
        for track in ("1", "2", "3"):
            _curve_run(gradual, agent, track, 0, [60, 90, 240, 420, 1000])
            _curve_run(jump, agent, track, 0, [60, 35, 40, 199, 1000])
    result = compare({"gradual": gradual, "jump": jump})
    (row,) = [r for r in result["shape"] if (r["agent"], r["track"]) == ("sac", "2")]
    assert row["looks"] == {"gradual": "420 (420/2)", "jump": "199 (199/0)"}
    check = _check(result, "Task 1: learning is gradual")
    assert check["real"].startswith("yes")
    assert check["looks"]["gradual"].startswith("yes (6 of 6 runs")
    assert check["looks"]["jump"].startswith("no (0 of 6 runs")
    _curve_run(tmp_path / "partial", "dreamer", "1", 0, [60, 1000])
    partial = _check(compare({"p": tmp_path / "partial"}), "Task 1: learning is gradual")
    assert partial["looks"]["p"].startswith("not yet (so far no")


def test_the_page_draws_every_runs_episode_lengths(tmp_path):
    _curve_run(tmp_path / "room", "dreamer", "1", 0, [60, 240, 1000])
    result = write_compare({"room": tmp_path / "room"}, tmp_path / "out" / "CMP.md")
    assert result["figure"] == "CMP_curves.png"
    assert (tmp_path / "out" / "CMP_curves.png").stat().st_size > 10_000
    assert "![episode lengths vs driving steps, every run](CMP_curves.png)" in \
        (tmp_path / "out" / "CMP.md").read_text()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "figure" not in write_compare({"e": empty}, tmp_path / "out2" / "CMP.md")
