"""``donkey-l2d bench soak``: the trainer and a sim car as two real processes, their memory
sampled and every episode accounted for on both disks."""

import json

from donkey_l2d import cli
from donkey_l2d.bench import soak

KEYS = {"bench", "agent", "episodes", "steps", "sent", "acked", "rejected", "stored", "trained",
        "lost", "duplicates", "wall_s", "stalled", "car_exit", "trainer_exit", "rss_mb", "out",
        "ok"}


def test_a_tiny_soak_loses_nothing(tmp_path, capsys):
    rc = cli.main(["bench", "soak", "--episodes", "3", "--out", str(tmp_path), "--json"])
    r = json.loads(capsys.readouterr().out)
    assert set(r) == KEYS and json.loads((tmp_path / "soak.json").read_text()) == r
    assert r["sent"] == r["acked"] == r["stored"] == r["trained"] == 3
    assert r["lost"] == r["duplicates"] == r["rejected"] == 0 and not r["stalled"]
    assert r["car_exit"] == r["trainer_exit"] == 0
    for name in ("trainer", "car"):
        m = r["rss_mb"][name]
        assert 20 < m["start"] <= m["peak"] and 20 < m["end"] <= m["peak"], (name, m)
        assert abs(m["growth_pct"] - 100 * (m["end"] - m["start"]) / m["start"]) < 0.5  # rounding
    assert rc == (0 if r["ok"] else 1)  # 3 episodes are too few to judge growth by
    # the verdict: any loss, duplicate or 10 % of growth fails the run
    grown = {**r["rss_mb"], "car": {**r["rss_mb"]["car"], "growth_pct": 10.0}}
    fine = {**r, "rss_mb": {k: {**m, "growth_pct": 0.0} for k, m in r["rss_mb"].items()}}
    assert soak._ok(fine, 3)
    assert not soak._ok({**fine, "lost": 1}, 3) and not soak._ok({**fine, "duplicates": 1}, 3)
    assert not soak._ok({**fine, "rss_mb": grown}, 3) and not soak._ok(fine, 4)
