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


def _threads_while_training(core: TrainerCore) -> list[int]:
    """torch's thread count inside the learner's updates, episode by episode."""
    seen: list[int] = []
    train = core.learner.train

    def counting(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return train(*args, **kwargs)
    core.learner.train = counting  # type: ignore[method-assign]
    return seen


@pytest.mark.parametrize("train_while_driving, expected", [(False, 2), (True, 1)])
def test_loop_trains_on_every_core_unless_the_car_drives_meanwhile(
        cores, tmp_path, keep_torch_threads, monkeypatch, train_while_driving, expected):
    """The alternating loop's car stands still while the trainer trains: both cores train.
    A car that drives on (train-while-driving, here on this machine) keeps one."""
    from donkey_l2d.bench import loop

    cores(2)
    made: list[tuple[TrainerCore, list[int]]] = []
    real = loop.trainer_core

    def spying(cfg, workdir):
        core = real(cfg, workdir)
        made.append((core, _threads_while_training(core)))
        return core
    monkeypatch.setattr(loop, "trainer_core", spying)
    cfg = loop.LoopConfig(agent="example", episodes=2, episode_steps=30, warmup_steps=2,
                          stop_at_full=False, train_while_driving=train_while_driving)
    loop.run_loop(cfg, tmp_path / "run")
    [(core, during)] = made
    assert core.threads == expected
    assert during and set(during) == {expected}
