"""The CPU class every benchmark records: from the feature flags, capped by the variables that
make a big CPU run PyTorch's smaller kernels."""

import json

import pytest

from donkey_l2d import cpu
from donkey_l2d.cli import main

AVX2 = {"avx", "avx2", "fma"}
AVX512 = AVX2 | {"avx512f", "avx512bw", "avx512vl"}


@pytest.mark.parametrize("flags, expected", [
    (set(), "baseline"), ({"avx"}, "baseline"), (AVX2, "avx2"), (AVX512, "avx512"),
    (AVX512 | {"avx512_bf16"}, "avx512_bf16"),
    (AVX512 | {"avx512_bf16", "amx_bf16", "amx_tile"}, "amx")])
def test_hardware_class_from_flags(flags, expected):
    assert cpu.hardware_isa(flags) == expected
    assert cpu.isa_class(flags, env={}) == expected


@pytest.mark.parametrize("env, expected", [
    ({"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2"}, "avx2"),
    ({"ONEDNN_MAX_CPU_ISA": "AVX2"}, "avx2"),
    ({"ATEN_CPU_CAPABILITY": "avx2"}, "avx2"),
    ({"ONEDNN_MAX_CPU_ISA": "AVX512_CORE"}, "avx512"),
    ({"ONEDNN_MAX_CPU_ISA": "AVX512_CORE_BF16"}, "avx512_bf16"),
    ({"ONEDNN_MAX_CPU_ISA": "ALL"}, "amx"),
    ({"ATEN_CPU_CAPABILITY": "default"}, "baseline")])
def test_caps_lower_the_class_never_raise_it(env, expected):
    amx = AVX512 | {"avx512_bf16", "amx_bf16", "amx_tile"}
    assert cpu.isa_class(amx, env=env) == expected
    assert cpu.isa_class(AVX2, env=env) == ("baseline" if expected == "baseline" else "avx2")


def test_bf16_off_under_an_avx2_cap(monkeypatch):
    bf16 = AVX512 | {"avx512_bf16"}
    monkeypatch.setattr(cpu, "_flags", lambda: bf16)
    assert cpu.has_bf16()
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    assert not cpu.has_bf16()


def test_cpu_info_names_model_class_and_threads():
    info = cpu.cpu_info(threads=3)
    assert info["isa"] in cpu.ISA_CLASSES and info["threads"] == 3
    assert info["usable_cores"] >= 1 and isinstance(info["model"], str) and info["model"]
    assert "thread(s) of" in cpu.describe(info)


def test_benchmarks_record_the_cpu(capsys):
    assert main(["bench", "latency", "--agent", "example", "--steps", "20", "--json"]) == 0
    latency = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert latency["cpu"]["threads"] == 1 and latency["cpu"]["isa"] in cpu.ISA_CLASSES
    assert main(["bench", "updates", "--agent", "example", "--updates", "2", "--threads", "1",
                 "--json"]) == 0
    updates = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert updates["cpu"]["threads"] == 1 and updates["cpu"]["model"]
    assert updates["device"] == "cpu" and updates["gflop_per_update"] is None  # numpy agent


def test_updates_count_their_flops():
    """A torch learner's update is priced in FLOPs (torch's counter), so a timing can be read
    against the cores' peak."""
    from donkey_l2d.bench.agent_speed import bench_updates

    r = bench_updates("sac", updates=2, threads=1)
    assert r["gflop_per_update"] > 0.1 and r["gflop_per_s"] > 0
