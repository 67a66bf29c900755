"""Which CPU a figure was measured on, in the classes that decide PyTorch's speed here.

A training time means little without the CPU beside it: the same update ran 2x faster on an
AVX512-BF16 machine (bf16 convolutions) than on the AVX2 laptops most users have. The class
is what PyTorch actually runs, so the caps a user can set to emulate a smaller CPU on a bigger
one count: ``ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2`` makes an AVX-512 machine an
``avx2`` one for oneDNN (convolutions, matrix products) and ATen's vectorised kernels alike.
"""

from __future__ import annotations

import os
import platform
from collections.abc import Mapping

#: smallest to largest; every benchmark JSON's ``cpu.isa`` is one of these
ISA_CLASSES = ("baseline", "avx2", "avx512", "avx512_bf16", "amx")


def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of /proc/cpuinfo (empty elsewhere)."""
    out: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if not line.strip():
                    break
                key, _, value = line.partition(":")
                out[key.strip()] = value.strip()
    except OSError:
        pass
    return out


def hardware_isa(flags: set[str]) -> str:
    """The class the CPU's feature flags give (Linux /proc/cpuinfo names)."""
    if {"amx_bf16", "amx_tile"} <= flags:
        return "amx"
    if "avx512_bf16" in flags:
        return "avx512_bf16"
    if {"avx512f", "avx512bw", "avx512vl"} <= flags:
        return "avx512"
    if {"avx2", "fma"} <= flags:
        return "avx2"
    return "baseline"


def _onednn_cap(value: str) -> str | None:
    """The class an ``ONEDNN_MAX_CPU_ISA`` value allows (None: no cap)."""
    v = value.strip().upper()
    if not v or v in ("ALL", "DEFAULT"):
        return None
    if "AMX" in v:
        return "amx"
    if "BF16" in v or "FP16" in v or v.startswith("AVX10"):
        return "avx512_bf16"
    if v.startswith("AVX512"):
        return "avx512"
    if v.startswith("AVX2"):
        return "avx2"
    return "baseline"  # SSE41, AVX


def _aten_cap(value: str) -> str | None:
    v = value.strip().lower()
    if not v:
        return None
    return {"avx512": None, "avx2": "avx2"}.get(v, "baseline")


def isa_class(flags: set[str] | None = None, env: Mapping[str, str] | None = None) -> str:
    """The class PyTorch runs at: the hardware's, capped by the two variables above."""
    if env is None:
        env = os.environ
    found = hardware_isa(flags if flags is not None else _flags())
    caps = [c for c in (_onednn_cap(env.get("ONEDNN_MAX_CPU_ISA", "")),
                        _aten_cap(env.get("ATEN_CPU_CAPABILITY", ""))) if c is not None]
    return min([found, *caps], key=ISA_CLASSES.index)


def _flags() -> set[str]:
    return set(_cpuinfo().get("flags", "").split())


def has_bf16() -> bool:
    """bf16 dot products in hardware that PyTorch may use (avx512_bf16 or amx, not capped)."""
    return ISA_CLASSES.index(isa_class()) >= ISA_CLASSES.index("avx512_bf16")


def usable_cores() -> int:
    """Cores this process may run on (a container or ``taskset`` may allow fewer than exist)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def cpu_info(threads: int | None = None) -> dict:
    """The ``cpu`` key of every benchmark result. ``threads``: the torch threads the timed
    work used (default: torch's current setting)."""
    import torch

    info = _cpuinfo()
    flags = set(info.get("flags", "").split())
    return {"model": info.get("model name") or platform.processor() or platform.machine(),
            "isa": isa_class(flags), "hardware_isa": hardware_isa(flags),
            "torch_capability": torch.backends.cpu.get_cpu_capability(),
            "threads": threads if threads is not None else torch.get_num_threads(),
            "usable_cores": usable_cores(), "machine_cores": os.cpu_count(),
            "caps": {k: os.environ[k] for k in ("ONEDNN_MAX_CPU_ISA", "ATEN_CPU_CAPABILITY",
                                                "OMP_NUM_THREADS") if k in os.environ}}


def describe(cpu: dict) -> str:
    """One line for a report: ``AMD EPYC (avx2), 2 threads of 2 cores``."""
    return (f"{cpu['model']} ({cpu['isa']}), {cpu['threads']} thread(s) of "
            f"{cpu['usable_cores']} core(s)")
