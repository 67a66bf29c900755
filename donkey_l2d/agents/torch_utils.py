"""Torch helpers the learners share: checkpoints without pickle, and a CPU feature probe.

Checkpoints: tensors in safetensors, everything else in JSON.

A torch optimiser's ``state_dict()`` is ``{"state": {param_id: {key: tensor | number}},
"param_groups": [{...numbers..., "params": [ids]}]}``: its tensors go to safetensors under
``<prefix>/state/<param_id>/<key>`` and the rest (numbers, the groups) to a JSON-able dict.
"""

from __future__ import annotations

from typing import Any

import torch


def flatten_optimizer(prefix: str, optimizer: torch.optim.Optimizer
                      ) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, entry in sd["state"].items():
        for key, value in entry.items():
            if isinstance(value, torch.Tensor):
                tensors[f"{prefix}/state/{pid}/{key}"] = value.detach().clone().contiguous()
            else:
                scalars.setdefault(str(pid), {})[key] = value
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def unflatten_optimizer(prefix: str, optimizer: torch.optim.Optimizer,
                        tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    state: dict[int, dict[str, Any]] = {}
    head = f"{prefix}/state/"
    for name, value in tensors.items():
        if name.startswith(head):
            pid, key = name[len(head):].split("/", 1)
            state.setdefault(int(pid), {})[key] = value
    for pid, entry in meta["scalars"].items():
        state.setdefault(int(pid), {}).update(entry)
    groups = [{k: tuple(v) if k == "betas" else v for k, v in g.items()}
              for g in meta["param_groups"]]
    optimizer.load_state_dict({"state": state, "param_groups": groups})


def rng_to_json(rng) -> dict[str, Any]:
    """numpy Generator state (plain dicts and ints)."""
    return rng.bit_generator.state


def rng_from_json(rng, state: dict[str, Any]) -> None:
    rng.bit_generator.state = state


def cpu_has_bf16() -> bool:
    """AVX512-BF16 or AMX: bf16 dot products in hardware (Linux; False elsewhere)."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "").split()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags
