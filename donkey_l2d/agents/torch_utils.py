"""Torch helpers the agents share: learner checkpoints without pickle, and a CPU feature probe.

Checkpoints: tensors in safetensors, everything else in JSON.

A torch optimiser's ``state_dict()`` is ``{"state": {param_id: {key: tensor | number}},
"param_groups": [{...numbers..., "params": [ids]}]}``: its tensors go to safetensors under
``<prefix>/state/<param_id>/<key>`` and the rest (numbers, the groups) to a JSON-able dict.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from ..cpu import has_bf16
from ..tensor_spec import TensorSpec
from .base import DEVICES

if TYPE_CHECKING:
    from pathlib import Path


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


def rng_to_json(rng: np.random.Generator) -> Mapping[str, Any]:
    """numpy Generator state (plain dicts and ints)."""
    return rng.bit_generator.state


def rng_from_json(rng: np.random.Generator, state: dict[str, Any]) -> None:
    rng.bit_generator.state = state


def use_bf16(setting: str, device: torch.device) -> bool:
    """A learner's ``*_precision`` setting ("fp32", "bf16", "auto") on ``device``: bf16 only
    on the CPU, and with "auto" only where it has AVX512-BF16 or AMX that PyTorch may use
    (``donkey_l2d.cpu``: an ISA cap set to emulate a smaller CPU turns it off too, or an
    "avx2" timing would still run bf16 kernels)."""
    return device.type == "cpu" and (setting == "bf16" or (setting == "auto" and has_bf16()))


def pick_device(name: str) -> torch.device:
    """``auto``: CUDA when torch sees a GPU, else the CPU; ``cuda`` without one is an error
    that says why (a CPU build of torch, or no driver), not a crash at the first update."""
    if name not in DEVICES:
        raise ValueError(f"device must be one of {', '.join(DEVICES)}, got {name!r}")
    if name == "cuda" and not torch.cuda.is_available():
        build = "a CPU-only build" if torch.version.cuda is None else \
            f"built for CUDA {torch.version.cuda}, but it finds no GPU or driver"
        raise ValueError(f"device 'cuda': torch {torch.__version__} is {build}; use "
                         "--device cpu (or auto)")
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        return torch.device("cuda")
    return torch.device("cpu")


def run_convs(convs: torch.nn.Module, x: torch.Tensor, bf16: bool) -> torch.Tensor:
    """A learner's conv stack over a batch, float32 out. Channels-last always on the CPU:
    oneDNN's NCHW kernels are slow where a layer has one channel in or out (a Dreamer
    update's first conv took 57 ms forward + backward NCHW, 10 ms channels-last; its last
    transposed conv 104 ms and 45 ms; 2-core EPYC, avx2, one thread). ``bf16``: autocast the
    convs to bfloat16 (only worth it with AVX512-BF16 or AMX)."""
    if x.device.type != "cpu":
        return convs(x)
    x = x.contiguous(memory_format=torch.channels_last)
    if not bf16:
        return convs(x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = convs(x)
    return out.float()


def linear_at(net: torch.nn.Sequential, index: int) -> torch.nn.Linear:
    """The Linear layer ``net[index]`` of an :func:`mlp` (0: the first, -1: the head)."""
    layer = net[index]
    if not isinstance(layer, torch.nn.Linear):
        raise TypeError(f"layer {index} of the MLP is a {type(layer).__name__}, not a Linear")
    return layer


def mlp(n_in: int, n_out: int, hidden: int, layers: int,
        activation: type[torch.nn.Module]) -> torch.nn.Sequential:
    """``layers`` hidden layers of ``hidden`` units, each followed by ``activation``."""
    mods: list[torch.nn.Module] = []
    for i in range(layers):
        mods += [torch.nn.Linear(n_in if i == 0 else hidden, hidden), activation()]
    mods.append(torch.nn.Linear(hidden if layers else n_in, n_out))
    return torch.nn.Sequential(*mods)


# --- policy weights on the wire (car side too) -------------------------------------------------
def module_arrays(modules: dict[str, torch.nn.Module]) -> dict[str, np.ndarray]:
    """``<prefix>.<key>``: float32 numpy copies of each module's state."""
    return {f"{prefix}.{k}": v.detach().cpu().numpy().astype(np.float32, copy=True)
            for prefix, module in modules.items() for k, v in module.state_dict().items()}


def load_module_arrays(modules: dict[str, torch.nn.Module], tensors: dict[str, np.ndarray],
                       spec: TensorSpec, label: str,
                       hint: str = "") -> None:
    """Check ``tensors`` against the policy's ``spec`` (names, then shapes; ValueError naming
    the first mismatch, ``hint`` appended to a shape error), then copy them into
    ``modules``, laid out as :func:`module_arrays` writes them."""
    if set(tensors) != set(spec):
        missing, extra = sorted(set(spec) - set(tensors)), sorted(set(tensors) - set(spec))
        raise ValueError(f"{label} weights do not fit: missing {missing[:5]}, unexpected "
                         f"{extra[:5]}")
    for name, (_, shape) in spec.items():
        if tuple(np.shape(tensors[name])) != shape:
            raise ValueError(f"{label} weights: {name} has shape {np.shape(tensors[name])}, "
                             f"the policy needs {shape}{hint}")
    with torch.no_grad():
        for prefix, module in modules.items():
            for k, v in module.state_dict().items():
                v.copy_(torch.from_numpy(np.asarray(tensors[f"{prefix}.{k}"], np.float32)))


# --- whole learner checkpoints --------------------------------------------------------------
def save_checkpoint(folder: str | Path, stem: str, modules: dict[str, torch.nn.Module],
                    optimizers: dict[str, torch.optim.Optimizer], gen: torch.Generator,
                    rng: np.random.Generator,
                    meta: dict[str, Any], extra: dict[str, torch.Tensor] | None = None) -> None:
    """``<stem>.safetensors``: every module's state as ``<module>.<key>``, the optimiser
    tensors, ``extra`` and the torch RNG; ``<stem>.json``: ``meta`` + numpy RNG + optimiser
    scalars."""
    import json
    from pathlib import Path

    from safetensors.torch import save_file

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {f"{m}.{k}": v.detach().cpu().clone().contiguous()
               for m, mod in modules.items() for k, v in mod.state_dict().items()}
    tensors.update({k: v.detach().cpu().clone() for k, v in (extra or {}).items()})
    tensors["rng/torch"] = gen.get_state()
    optim_meta = {}
    for name, opt in optimizers.items():
        t, scalars = flatten_optimizer(f"optim/{name}", opt)
        tensors.update({k: v.cpu() for k, v in t.items()})
        optim_meta[name] = scalars
    save_file(tensors, str(folder / f"{stem}.safetensors"))
    full = {**meta, "rng_numpy": rng_to_json(rng), "optimizers": optim_meta}
    (folder / f"{stem}.json").write_text(json.dumps(full, indent=1))


def read_checkpoint_meta(folder: str | Path, stem: str) -> dict[str, Any]:
    import json
    from pathlib import Path

    return json.loads((Path(folder) / f"{stem}.json").read_text())


def restore_checkpoint(folder: str | Path, stem: str, meta: dict[str, Any],
                       modules: dict[str, torch.nn.Module],
                       optimizers: dict[str, torch.optim.Optimizer], gen: torch.Generator,
                       rng: np.random.Generator,
                       device: str = "cpu") -> dict[str, torch.Tensor]:
    """Load what :func:`save_checkpoint` wrote into the same modules and optimisers; returns
    all tensors (for the learner's ``extra`` ones)."""
    from pathlib import Path

    from safetensors.torch import load_file

    tensors = load_file(str(Path(folder) / f"{stem}.safetensors"), device=device)
    for m, mod in modules.items():
        mod.load_state_dict({k[len(m) + 1:]: v for k, v in tensors.items()
                             if k.startswith(m + ".")})
    gen.set_state(tensors["rng/torch"].cpu())
    for name, opt in optimizers.items():
        unflatten_optimizer(f"optim/{name}", opt, tensors, meta["optimizers"][name])
    rng_from_json(rng, meta["rng_numpy"])
    return tensors


# --- starting a task from another task's weights (Task 3 from Task 1) -----------------------
def widen_from_checkpoint(folder: str | Path, stem: str,
                          modules: dict[str, torch.nn.Module]) -> dict[str, torch.Tensor]:
    """Copy a checkpoint's module weights into modules whose action is WIDER (Task 1 steers,
    Task 3 also sets the speed). Our networks take the action as the LAST input columns and
    put Gaussian heads' outputs as ``[means | stds]`` rows, so a tensor that differs only in
    its input columns gets the old columns first, and one that differs in its rows gets each
    old half at the start of the new half; the new rows and columns keep their fresh
    initialisation. Any other mismatch is a ValueError. Returns all checkpoint tensors."""
    from pathlib import Path

    from safetensors.torch import load_file

    tensors = load_file(str(Path(folder) / f"{stem}.safetensors"))
    with torch.no_grad():
        for m, mod in modules.items():
            for k, new in mod.state_dict().items():
                name = f"{m}.{k}"
                if name not in tensors:
                    raise ValueError(f"{folder}: no {name} in the checkpoint (another agent?)")
                _widen_into(new, tensors[name].to(new.dtype), name)
    return tensors


def _widen_into(new: torch.Tensor, old: torch.Tensor, name: str) -> None:
    if new.shape == old.shape:
        new.copy_(old)
    elif new.dim() == 2 and new.shape[0] == old.shape[0] and new.shape[1] > old.shape[1]:
        new[:, : old.shape[1]] = old  # extra action inputs
    elif new.dim() in (1, 2) and new.shape[1:] == old.shape[1:] and new.shape[0] > old.shape[0] \
            and new.shape[0] % 2 == 0 and old.shape[0] % 2 == 0:
        half_new, half_old = new.shape[0] // 2, old.shape[0] // 2  # [means | stds] heads
        new[:half_old] = old[:half_old]
        new[half_new:half_new + half_old] = old[half_old:]
    else:
        raise ValueError(f"cannot start {name} {tuple(new.shape)} from {tuple(old.shape)}")


def set_head_action(head: torch.nn.Linear, index: int, pre_tanh: float) -> None:
    """Make a ``[means | stds]`` head's mean of action ``index`` the constant ``pre_tanh``
    (zero weights): a newly controlled action starts where the old task held it."""
    with torch.no_grad():
        head.weight[index].zero_()
        head.bias[index] = pre_tanh
