"""The trainer's thread rule: --threads, else OMP_NUM_THREADS, else one core fewer than the
machine; and the sim car the updates benchmark runs beside the trainer."""

import time

import pytest
import torch

from donkey_l2d import torch_threads
from donkey_l2d.bench.agent_speed import sim_car_beside
from donkey_l2d.trainer import service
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


@pytest.mark.parametrize("n, expected", [(1, 1), (2, 1), (8, 7)])
def test_default_leaves_one_core(cores, n, expected):
    cores(n)
    assert torch_threads.trainer_threads() == expected


def test_omp_num_threads_then_the_option_win(cores, monkeypatch):
    cores(8)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert torch_threads.trainer_threads() == 3
    assert torch_threads.trainer_threads(5) == 5
    monkeypatch.setenv("OMP_NUM_THREADS", "lots")  # not a count: the core rule
    assert torch_threads.trainer_threads() == 7


def test_bad_count_names_the_option():
    with pytest.raises(ValueError, match="--threads must be >= 1, got 0"):
        torch_threads.trainer_threads(0)


def test_trainer_core_sets_the_threads_it_reports(tmp_path, keep_torch_threads):
    core = TrainerCore("example", tmp_path / "data", threads=1)
    assert core.threads == 1 and torch.get_num_threads() == 1


def test_trainer_cli_rejects_zero_threads(tmp_path, capsys):
    code = service.main(["--agent", "example", "--broker", "mqtt://127.0.0.1:1",
                         "--data-dir", str(tmp_path / "d"), "--threads", "0"])
    err = capsys.readouterr().err
    assert code == 2 and "--threads must be >= 1" in err and "Traceback" not in err


def test_sim_car_beside_drives_until_the_block_ends():
    with sim_car_beside("random") as car:
        first = car.steps()
        time.sleep(1.0)
        assert car.steps() > first > 0
    assert car.proc.poll() is not None
