"""Train the imitation CNN on donkeycar tubs and write what the car drives (workstation side).

``train_imitation(tubs, out)`` reads the tubs (``data.py``), holds out a random
``val_fraction`` of the records, trains both heads with cross-entropy (Adam, donkeycar's
batch, rate and early stopping, ``config.py``), keeps the epoch with the lowest validation
loss, and writes three files:

- ``out`` (``models/imitation.l2dw``): the weights in the wire format of every agent
  (``protocol.weights.pack_weights``, agent "imitation"), which the car checks against its policy's
  spec before driving them;
- ``out`` with ``.png``: the training curves (loss and bin accuracy per epoch);
- ``out`` with ``.json``: the config, per-epoch metrics, the best epoch and the data used.

Metric keys: ``train/...`` (averaged over the epoch's batches, dropout on) and ``val/...``
(dropout off): ``loss``, ``steering_acc`` and ``speed_acc`` (the argmax bin is the target
bin), ``steering_mae`` (argmax bin centre vs the recorded steering).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ...protocol.weights import pack_weights
from ...tasks import get_task
from ...tubs import find_tubs
from . import AGENT
from .config import ImitationConfig
from .data import Demonstrations, load_demonstrations
from .network import (
    STEERING_BINS,
    THROTTLE_BINS,
    CategoricalCNN,
    bin_centres,
    new_network,
    to_bins,
    to_input,
)
from .policy import export_weights

#: the weights' policy version: 0 means untrained on the car, a trained clone is 1
TRAINED_VERSION = 1


def train_imitation(tubs: list[Path], out: Path, task: str = "speed", epochs: int | None = None,
                    batch: int | None = None, lr: float | None = None,
                    val_fraction: float = 0.1, seed: int = 0, progress: bool = True,
                    config: ImitationConfig | None = None) -> dict:
    """Train on ``tubs`` (tub folders or folders of tubs) and write ``out`` (+ .png, .json).

    ``epochs``, ``batch`` and ``lr`` left None take ``config``'s values (default
    :class:`ImitationConfig`); ``task``, ``val_fraction`` and ``seed`` replace its own.
    Returns the summary written to the JSON file. ValueError with a readable message for:
    no tubs, a path that is not a tub, too few usable records, frames of the wrong shape.
    """
    given: dict[str, Any] = {"task": task, "epochs": epochs, "batch": batch, "lr": lr,
                             "val_fraction": val_fraction, "seed": seed}
    cfg = replace(config or ImitationConfig(), **{k: v for k, v in given.items() if v is not None})
    t0 = time.perf_counter()
    demos = load_demonstrations(find_tubs(tubs), get_task(cfg.task), progress)
    _check_enough(demos, cfg)
    read_s = time.perf_counter() - t0
    train_idx, val_idx = split(len(demos), cfg.val_fraction, cfg.seed)
    net, history, best = fit(demos, train_idx, val_idx, cfg, progress)
    summary = {"config": cfg.to_dict(), **_data_summary(demos, train_idx, val_idx),
               "best_epoch": best, "best": history[best - 1], "history": history,
               "read_s": round(read_s, 2), "train_s": round(time.perf_counter() - t0 - read_s, 2)}
    write_outputs(Path(out), net, summary, cfg)
    return summary


def _data_summary(demos: Demonstrations, train_idx: np.ndarray, val_idx: np.ndarray) -> dict:
    return {"records": len(demos), "train_records": len(train_idx), "val_records": len(val_idx),
            "tubs": demos.tubs, "sources": demos.sources, "skipped": demos.skipped,
            "tub_tasks": demos.tub_tasks, "tub_models": demos.tub_models}


def _check_enough(demos: Demonstrations, cfg: ImitationConfig) -> None:
    if len(demos) < cfg.min_records:
        dropped = ", ".join(f"{n} {why}" for why, n in demos.skipped.items()) or "none"
        raise ValueError(f"only {len(demos)} usable records in {len(demos.tubs)} tub(s) (dropped: "
                         f"{dropped}); imitation needs at least {cfg.min_records}: record more, "
                         "e.g. python manage.py drive --sim --model expert --episodes 10")


def split(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random (train, validation) record indices; at least one record in each."""
    order = np.random.default_rng(seed).permutation(n)
    n_val = min(max(1, round(n * val_fraction)), n - 1)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def fit(demos: Demonstrations, train_idx: np.ndarray, val_idx: np.ndarray,
        cfg: ImitationConfig, progress: bool) -> tuple[CategoricalCNN, list[dict], int]:
    """Train with early stopping; returns the best epoch's network, the history and that
    epoch (1-based). torch's global RNG (dropout) is restored afterwards."""
    from tqdm import trange

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        net = new_network(cfg.seed)
        opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
        rng = np.random.default_rng(cfg.seed + 1)
        targets = _Targets.of(demos, cfg)
        history: list[dict] = []
        best, best_loss, best_state = 0, math.inf, None
        bar = trange(cfg.epochs, desc="epochs", unit="epoch", disable=not progress)
        for epoch in bar:
            tr = run_epoch(net, demos, targets, rng.permutation(train_idx), cfg, opt, progress)
            va = run_epoch(net, demos, targets, val_idx, cfg, None, progress)
            history.append({"epoch": epoch + 1, **_prefixed("train", tr), **_prefixed("val", va)})
            bar.set_postfix(train=f"{tr['loss']:.3f}", val=f"{va['loss']:.3f}",
                            steer_acc=f"{va['steering_acc']:.2f}")
            if va["loss"] < best_loss - cfg.min_delta:
                best, best_loss = epoch + 1, va["loss"]
                best_state = {k: v.clone() for k, v in net.state_dict().items()}
            elif epoch + 1 - best >= cfg.patience:
                break
        bar.close()
        if best_state is None:
            raise ValueError("imitation: the validation loss was never finite; nothing to keep")
        net.load_state_dict(best_state)
    return net.eval(), history, best


class _Targets:
    """Bin indices of every record, and the loss weights for the task."""

    def __init__(self, steering: torch.Tensor, speed: torch.Tensor, values: torch.Tensor,
                 w_steer: float, w_speed: float) -> None:
        self.steering, self.speed, self.values = steering, speed, values
        self.w_steer, self.w_speed = w_steer, w_speed

    @classmethod
    def of(cls, demos: Demonstrations, cfg: ImitationConfig) -> _Targets:
        w_speed = cfg.speed_weight if get_task(cfg.task).controls_speed else 0.0
        return cls(torch.from_numpy(to_bins(demos.steering, STEERING_BINS)),
                   torch.from_numpy(to_bins(demos.speed, THROTTLE_BINS)),
                   torch.from_numpy(demos.steering), cfg.steering_weight, w_speed)


def run_epoch(net: CategoricalCNN, demos: Demonstrations, targets: _Targets, idx: np.ndarray,
              cfg: ImitationConfig, opt: torch.optim.Optimizer | None, progress: bool
              ) -> dict[str, float]:
    """One pass over ``idx`` in batches: training when ``opt`` is given, else evaluation."""
    from tqdm import tqdm

    net.train(opt is not None)
    centres = torch.from_numpy(bin_centres(STEERING_BINS))
    sums = np.zeros(4)
    starts = range(0, len(idx), cfg.batch)
    desc = "  train" if opt is not None else "  val"
    with torch.set_grad_enabled(opt is not None):
        for s in tqdm(starts, desc=desc, unit="batch", leave=False, disable=not progress):
            i = idx[s:s + cfg.batch]
            steer_logits, speed_logits = net(to_input(demos.frames[i]))
            ts, tv = targets.steering[i], targets.speed[i]
            loss = (targets.w_steer * F.cross_entropy(steer_logits, ts)
                    + targets.w_speed * F.cross_entropy(speed_logits, tv))
            if opt is not None:
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
            steer_bin = steer_logits.argmax(1)
            sums += len(i) * np.array([
                loss.item(), (steer_bin == ts).float().mean().item(),
                (speed_logits.argmax(1) == tv).float().mean().item(),
                (centres[steer_bin] - targets.values[i]).abs().mean().item()])
    loss, steer_acc, speed_acc, mae = sums / max(len(idx), 1)
    return {"loss": loss, "steering_acc": steer_acc, "speed_acc": speed_acc, "steering_mae": mae}


def _prefixed(prefix: str, metrics: dict[str, float]) -> dict[str, float]:
    return {f"{prefix}/{k}": round(float(v), 5) for k, v in metrics.items()}


# --- outputs ---------------------------------------------------------------------------------
def write_outputs(out: Path, net: CategoricalCNN, summary: dict, cfg: ImitationConfig) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    message = pack_weights(export_weights(net), agent=AGENT,
                           policy_version=TRAINED_VERSION, config_hash=cfg.hash())
    _write_atomic(out, message)
    summary["weights"] = str(out)
    summary["curves"] = str(out.with_suffix(".png"))
    plot_curves(summary["history"], summary["best_epoch"], out.with_suffix(".png"),
                speed=get_task(cfg.task).controls_speed)
    _write_atomic(out.with_suffix(".json"), json.dumps(summary, indent=1).encode())


def _write_atomic(path: Path, data: bytes) -> None:
    """A car may read ``path`` at any moment: it must see the old file or the whole new one."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def plot_curves(history: list[dict], best_epoch: int, path: Path, speed: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, (ax_loss, ax_acc) = plt.subplots(1, 2, figsize=(10, 4))
    for split_name, style in (("train", "-"), ("val", "--")):
        ax_loss.plot(epochs, [h[f"{split_name}/loss"] for h in history], style, label=split_name)
        heads = ("steering", "speed") if speed else ("steering",)
        for head in heads:
            ax_acc.plot(epochs, [h[f"{split_name}/{head}_acc"] for h in history], style,
                        label=f"{split_name} {head}")
    for ax, title in ((ax_loss, "weighted cross-entropy"), (ax_acc, "bin accuracy")):
        ax.axvline(best_epoch, color="grey", lw=0.8, label=f"best epoch {best_epoch}")
        ax.set_xlabel("epoch")
        ax.set_title(title)
        ax.legend(fontsize=8)
    fig.suptitle("imitation: donkeycar categorical CNN on tubs")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
