"""The training loop shared by every task: seeded, resumable, logged per epoch, DDP-ready.

A task supplies three callables (batches, validation, model); the loop owns optimization, checkpoints of the
training state every few minutes, a JSON log and the progress bar. Under ``torchrun`` it wraps the model in
DistributedDataParallel (gloo on CPU, nccl on CUDA); every rank draws its own batches, rank 0 logs and saves.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor, nn
from tqdm import tqdm

from ..sparse.tensor import SparseTensor
from .losses import balanced_bce

__all__ = ["TrainConfig", "train", "distributed_context"]

log = logging.getLogger(__name__)

Batch = tuple[SparseTensor, Any]  # input tensor and target: labels float [N] per row, or what loss_fn takes


@dataclass(frozen=True)
class TrainConfig:
    """Optimization schedule.

    Attributes:
        steps: optimizer steps in all.
        lr: peak Adam learning rate (cosine decay to 1 % after a 5 % warm-up).
        weight_decay: AdamW weight decay.
        steps_per_epoch: steps between validations / log entries.
        save_every_s: seconds between resumable state files.
        seed: seeds torch on every rank (rank added).
        grad_clip: max gradient norm.
    """

    steps: int = 1000
    lr: float = 2e-3
    weight_decay: float = 1e-4
    steps_per_epoch: int = 100
    save_every_s: float = 180.0
    seed: int = 0
    grad_clip: float = 10.0


def distributed_context() -> tuple[int, int]:
    """(rank, world size); initializes the process group when launched by torchrun."""
    if "RANK" in os.environ and "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1:
        if not dist.is_initialized():
            dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _lr_factor(step: int, steps: int) -> float:
    warm = max(1, steps // 20)
    if step < warm:
        return (step + 1) / warm
    progress = (step - warm) / max(1, steps - warm)
    return 0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * progress))


def train(
    model: nn.Module,
    batches: Callable[[int, int], Batch],
    validate: Callable[[nn.Module], dict[str, float]],
    config: TrainConfig,
    out_dir: str | Path,
    *,
    device: str | torch.device = "cpu",
    loss_fn: Callable[[Tensor, Tensor], Tensor] = balanced_bce,
) -> list[dict[str, Any]]:
    """Train ``model`` and return the per-epoch log (also written to ``out_dir/log.json``).

    Args:
        model: maps a SparseTensor to logits [N].
        batches: ``batches(step, rank) -> (SparseTensor, target)``, a pure function of its arguments so that a
            resumed run sees the same data; the target (labels [N], or an object with ``.to(device)``) goes to
            ``loss_fn``.
        validate: ``validate(model) -> metrics`` (model in eval mode, no grad), run on rank 0 every epoch.
        config: schedule.
        out_dir: holds ``state.pt`` (resumable), ``log.json`` and is created if needed.
        device: training device.
        loss_fn: ``loss_fn(logits, target)``.
    """
    rank, world = distributed_context()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed + rank)
    model = model.to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: _lr_factor(s, config.steps))
    state_path = out_dir / "state.pt"
    history: list[dict[str, Any]] = []
    start = 0
    if state_path.exists():
        state = torch.load(state_path, map_location=device, weights_only=True)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        history = json.loads(state["history"])
        start = int(state["step"])
        log.info("resumed from %s at step %d", state_path, start)
    net = nn.parallel.DistributedDataParallel(model) if world > 1 else model

    def save(step: int) -> None:
        if rank:
            return
        tmp = state_path.with_suffix(".tmp")
        torch.save({"model": model.state_dict(), "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(), "step": step, "history": json.dumps(history),
                    "config": json.dumps(asdict(config))}, tmp)
        tmp.replace(state_path)  # atomic: a run stopped mid-write keeps the previous state

    last_save = time.monotonic()
    began = time.monotonic() - (history[-1]["wall_s"] if history else 0.0)
    losses: list[float] = []
    bar = tqdm(range(start, config.steps), initial=start, total=config.steps, disable=rank != 0,
               desc=f"train {out_dir.name}", dynamic_ncols=True)
    for step in bar:
        net.train()
        x, target = batches(step, rank)
        logits = net(x)
        loss = loss_fn(logits, target.to(logits.device))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        scheduler.step()
        losses.append(loss.item())
        bar.set_postfix(loss=f"{losses[-1]:.4f}")
        done = step + 1
        if done % config.steps_per_epoch == 0 or done == config.steps:
            if rank == 0:
                model.eval()
                with torch.no_grad():
                    metrics = validate(model)
                entry = {"epoch": done // config.steps_per_epoch, "step": done,
                         "train_loss": sum(losses) / len(losses), "wall_s": time.monotonic() - began,
                         "lr": scheduler.get_last_lr()[0], **metrics}
                history.append(entry)
                losses.clear()
                (out_dir / "log.json").write_text(json.dumps(history, indent=1))
                log.info("step %d %s", done, {k: round(v, 4) if isinstance(v, float) else v for k, v in entry.items()})
                bar.write(f"step {done}: " + ", ".join(f"{k}={v:.4g}" for k, v in entry.items()
                                                      if isinstance(v, float)))
        if time.monotonic() - last_save > config.save_every_s:
            save(done)
            last_save = time.monotonic()
    save(config.steps)
    if world > 1:
        dist.barrier()
    return history
