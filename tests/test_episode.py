"""The episode state machine: transitions, rewards, terminal vs truncation, never blocking."""

import pytest

from donkey_l2d.episode_state import State
from donkey_l2d.parts.episode import EpisodeManager
from donkey_l2d.tasks import get_task


def _loop(m, n, **kw):
    return [m.run(**kw) for _ in range(n)]


def test_waits_for_start_then_warms_up_then_drives():
    m = EpisodeManager(warmup_steps=3)
    state, driving, *_ = m.run()
    assert state == State.READY and not driving
    assert all(not out[1] for out in _loop(m, 5))  # no start signal: never drives
    resets = []
    m.on_reset = lambda: resets.append(1)
    outs = [m.run(start=True)] + _loop(m, 3)
    assert [o[0] for o in outs] == ["warmup", "warmup", "warmup", "driving"]
    assert [o[1] for o in outs] == [False, False, False, True]
    assert outs[-1][2] == 0 and outs[-1][3] is None  # first driving step: nothing paid yet
    assert resets == [1]


def test_task1_rewards_and_disengagement_is_terminal():
    m = EpisodeManager(warmup_steps=0, auto_start=True)
    m.run()  # the start loop
    outs = _loop(m, 5, speed=0.5)
    assert [o[3] for o in outs] == [None, 1.0, 1.0, 1.0, 1.0]
    end = m.run(disengaged=True, speed=0.5)
    state, driving, step, reward, terminal, truncated, eid = end
    assert (state, driving, reward, terminal, truncated) == ("ended", False, -10.0, True, False)
    h = m.history[-1]
    assert (h["episode_id"], h["steps"], h["return"], h["terminal"]) == (eid, 5, -6.0, True)
    assert h["driving_s"] >= 0 and h["policy_wait_s"] >= 0


def test_time_limit_is_truncation_not_terminal():
    m = EpisodeManager(warmup_steps=0, auto_start=True, max_steps=10)
    outs = _loop(m, 12)
    assert sum(o[1] for o in outs) == 10  # ten actions
    last = outs[-1]
    assert last[4] is False and last[5] is True and last[3] == 1.0
    assert m.history[-1]["return"] == 10.0


def test_manual_stop_ends_the_episode_at_once():
    m = EpisodeManager(warmup_steps=0, auto_start=True)
    _loop(m, 4)
    out = m.run(stop=True)
    assert out[0] == "ended" and out[4] is True


def test_task3_reward_is_proportional_to_speed():
    task = get_task("speed")
    m = EpisodeManager(task, warmup_steps=0, auto_start=True)
    m.run()
    m.run(speed=0.0)
    assert m.run(speed=0.8)[3] == pytest.approx(0.8 / task.max_speed)
    assert m.run(speed=task.max_speed)[3] == pytest.approx(1.0)
    assert m.run(disengaged=True, speed=0.8)[3] == pytest.approx(-10 * 0.8 / task.max_speed)


def test_waits_for_weights_and_stops_after_max_episodes():
    ready = {"ok": False}
    m = EpisodeManager(warmup_steps=0, auto_start=True, max_episodes=2,
                       ready_check=lambda: ready["ok"])
    assert m.run()[0] == "waiting_weights"
    ready["ok"] = True
    for _ in range(2):
        assert m.run()[0] == "warmup"
        assert m.run()[1] is True
        assert m.run(disengaged=True)[0] == "ended"
    assert m.done
    assert all(o[0] == "ready" and not o[1] for o in _loop(m, 5))  # no third episode
    assert len({h["episode_id"] for h in m.history}) == 2


def test_bad_arguments():
    with pytest.raises(ValueError, match="max_steps"):
        EpisodeManager(max_steps=0)
    with pytest.raises(ValueError, match="unknown task"):
        EpisodeManager(task="fly")


def test_the_start_loop_never_drives_even_without_warmup():
    """The loop that starts an episode read its sensors before on_reset: it must not act."""
    m = EpisodeManager(warmup_steps=0, auto_start=True)
    first, second = m.run(), m.run()
    assert first[0] == "warmup" and not first[1]
    assert second[0] == "driving" and second[1] and second[2] == 0


def test_the_sim_reset_pause_follows_a_disengagement_only():
    """After leaving the track the car stands still reset_s, as while a person puts it
    back; a full episode (time limit) needs no putting back."""
    now = {"t": 0.0}
    m = EpisodeManager(warmup_steps=0, auto_start=True, max_steps=3, reset_s=10.0)
    m.clock = lambda: now["t"]
    m.run(), m.run()
    assert m.run(disengaged=True)[0] == "ended"
    now["t"] = 9.9
    assert all(o[0] == "ready" for o in _loop(m, 3))  # still being put back
    now["t"] = 10.1
    assert m.run()[0] == "warmup"
    _loop(m, 4)  # drives 3 steps: the time limit
    assert m.history[-1]["end_reason"] == "time_limit" and m.history[-1]["reset_s"] == 10.0
    assert m.run()[0] == "warmup"  # at once
    _loop(m, 4)
    assert m.history[-1]["reset_s"] == 0.0 and m.history[0]["reset_s"] == 0.0


def test_negative_reset_is_a_config_error():
    from donkey_l2d.config import ConfigError, L2DSettings

    with pytest.raises(ConfigError, match="SIM_RESET_S"):
        L2DSettings(SIM_RESET_S=-1.0).check()
    with pytest.raises(ConfigError, match="L2D_DRIVE_AHEAD"):
        L2DSettings(L2D_DRIVE_AHEAD=0).check()
