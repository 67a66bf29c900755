"""The trainer's thread rule: --threads, else OMP_NUM_THREADS, else every core (one fewer
with a car driving beside the trainer), checked in the thread that trains; and the sim car
the updates benchmark runs beside the trainer."""


import pytest
import torch

from donkey_l2d import torch_threads
from donkey_l2d.trainer.core import TrainerCore


@pytest.fixture
def cores(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)

    def set_cores(n):
        monkeypatch.setattr(torch_threads.os, "sched_getaffinity", lambda pid: set(range(n)))
    return set_cores


@pytest.fixture
def keep_torch_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("n, alone, beside", [(1, 1, 1), (2, 2, 1), (8, 8, 7)])
def test_default_takes_every_core_but_one_beside_a_car(cores, n, alone, beside):
    cores(n)
    assert torch_threads.trainer_threads() == alone
    assert torch_threads.trainer_threads(car_beside=True) == beside


def test_omp_num_threads_then_the_option_win(cores, monkeypatch):
    cores(8)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert torch_threads.trainer_threads() == 3
    assert torch_threads.trainer_threads(5) == 5
    monkeypatch.setenv("OMP_NUM_THREADS", "lots")  # not a count: the core rule
    assert torch_threads.trainer_threads() == 8


def test_bad_count_names_the_option():
    with pytest.raises(ValueError, match="--threads must be >= 1, got 0"):
        torch_threads.trainer_threads(0)


def test_trainer_core_sets_the_threads_it_reports(tmp_path, keep_torch_threads):
    core = TrainerCore("example", tmp_path / "data", threads=1)
    assert core.threads == 1 and torch.get_num_threads() == 1


def _threads_per_update(core: TrainerCore) -> list[tuple[int, bool]]:
    """(torch's thread count, whether a car was driving) at every update of the learner."""
    seen: list[tuple[int, bool]] = []
    fit = core._fit_threads

    def watching():
        fit()
        seen.append((torch.get_num_threads(), core.car_driving is None or core.car_driving()))
    core._fit_threads = watching  # type: ignore[method-assign]
    return seen


def _loop_threads(monkeypatch, tmp_path, **kw) -> tuple[TrainerCore, list]:
    from donkey_l2d.trainer import loop

    made: list[tuple[TrainerCore, list]] = []
    real = loop.trainer_core

    def spying(cfg, workdir):
        core = real(cfg, workdir)
        made.append((core, _threads_per_update(core)))
        return core
    monkeypatch.setattr(loop, "trainer_core", spying)
    cfg = loop.LoopConfig(agent="example", stop_at_full=False, warmup_steps=2, **kw)
    loop.run_loop(cfg, tmp_path / "run")
    [(core, seen)] = made
    return core, seen


def test_the_alternating_loop_trains_on_every_core(cores, tmp_path, keep_torch_threads,
                                                    monkeypatch):
    """Its car stands still while the trainer trains: both cores train."""
    cores(2)
    core, seen = _loop_threads(monkeypatch, tmp_path, episodes=2, episode_steps=30)
    assert seen and {n for n, _ in seen} == {2}
    assert (core.threads_free, core.threads_beside) == (2, 2)


def test_beside_a_car_that_drives_meanwhile_it_leaves_a_core_only_while_it_drives(
        cores, tmp_path, keep_torch_threads, monkeypatch):
    """Train-while-driving on this machine: one thread while the car drives (its status
    says so), both while it stands still (here: 1 s after each disengagement, as a person
    puts it back), never both while it drives."""
    cores(2)
    core, seen = _loop_threads(monkeypatch, tmp_path, episodes=6, episode_steps=100,
                               train_while_driving=True, reset_s=1.0, updates=400)
    assert (core.threads_free, core.threads_beside) == (2, 1)
    assert all(n == (1 if driving else 2) for n, driving in seen)
    assert {n for n, _ in seen} == {1, 2}
