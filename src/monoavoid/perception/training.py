"""`monoavoid train-depth`: Huber loss (delta = 1) on normalised images and depths, Adam, a validation pass
each epoch, TensorBoard curves, resumable checkpoints and early stopping on the validation Huber loss."""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from monoavoid.perception.collection import DepthDataset, load_depth_dataset
from monoavoid.perception.estimator import bf16_supported
from monoavoid.perception.metrics import depth_metrics
from monoavoid.perception.network import MAX_DEPTH_M, DepthNet, denormalise_depth, normalise_depth, normalise_images
from monoavoid.weights_io import (
    atomic_write_text,
    changed_settings,
    git_revision,
    load_tensors,
    optimizer_tensors,
    restore_optimizer,
    save_tensors,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainDepthConfig:
    data_dir: str = "data/depth"
    more_data_dirs: tuple[str, ...] = ()
    """Further collect-depth folders trained on with data_dir (e.g. the paper's course and the mix family)."""
    out_dir: str = "runs/depth"
    init_weights: str | None = None
    """Start from these depth weights (fine-tuning) instead of a fresh initialisation."""
    epochs: int = 30
    batch_size: int = 32
    learning_rate: float = 1e-3
    """Adam; cosine-decayed to 5 % over `epochs`."""
    patience: int = 5
    """Stop after this many epochs without a better validation Huber loss."""
    frames_in: int = 1
    """Consecutive frames stacked on the channel axis (paper's sequence variant; 1 = single image)."""
    flip_augment: bool = True
    """Mirror image and depth left-right with p = 0.5 (the street is symmetric)."""
    seed: int = 0
    threads: int = 2
    bf16: bool = True
    """bf16 autocast where the CPU supports it (about 3.5x faster here); fp32 otherwise."""

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "frames_in", "threads", "patience"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be positive, got {self.learning_rate}")


def load_depth_datasets(data_dirs: list[str]) -> DepthDataset:
    """Several collections as one data set (their course seeds must not overlap: the split is by course)."""
    parts = [load_depth_dataset(d) for d in data_dirs]
    seeds = [set(np.unique(p.course_seed).tolist()) for p in parts]
    for i in range(len(parts)):
        for j in range(i):
            if seeds[i] & seeds[j]:
                raise ValueError(f"{data_dirs[j]} and {data_dirs[i]} share course seeds; collect one of them with "
                                 "another --seed")
    if len(parts) == 1:
        return parts[0]
    return DepthDataset(**{f.name: np.concatenate([getattr(p, f.name) for p in parts])
                           for f in dataclasses.fields(DepthDataset)})


def history_indices(data: DepthDataset, frames_in: int) -> np.ndarray:
    """(N, frames_in) frame indices, oldest first: the frame and its predecessors in the same 10 Hz clip,
    the earliest repeated where the clip is shorter."""
    n = len(data)
    out = np.tile(np.arange(n)[:, None], (1, frames_in))
    for lag in range(1, frames_in):
        previous = out[:, frames_in - lag].copy() - 1
        ok = (previous >= 0)
        ok[ok] &= (data.course_seed[previous[ok]] == data.course_seed[out[ok, frames_in - lag]]) & (
            data.steps[previous[ok]] == data.steps[out[ok, frames_in - lag]] - 1
        )
        out[:, frames_in - lag - 1] = np.where(ok, previous, out[:, frames_in - lag])
    return out


def _batch(images: torch.Tensor, depth: torch.Tensor, history: np.ndarray, idx: np.ndarray, flip: np.ndarray | None):
    frames = images[torch.from_numpy(history[idx].reshape(-1))]  # [B*b, H, W, 3]
    b = history.shape[1]
    frames = (frames.reshape(len(idx), b, *frames.shape[1:]).permute(0, 2, 3, 1, 4)
              .reshape(len(idx), *frames.shape[1:3], 3 * b))
    x = normalise_images(frames)
    y = normalise_depth(depth[torch.from_numpy(idx)])[:, None]
    if flip is not None and flip.any():
        mask = torch.from_numpy(flip)
        x[mask] = x[mask].flip(-1)
        y[mask] = y[mask].flip(-1)
    return x.contiguous(memory_format=torch.channels_last), y


def evaluate_network(net: DepthNet, images: torch.Tensor, depth: torch.Tensor, history: np.ndarray, idx: np.ndarray,
                     use_bf16: bool, batch_size: int = 64) -> tuple[dict, np.ndarray]:
    """Metrics (depth_metrics) and estimates in metres for frames `idx`."""
    net.eval()
    estimates = []
    with torch.inference_mode():
        for start in range(0, len(idx), batch_size):
            x, _ = _batch(images, depth, history, idx[start : start + batch_size], None)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=use_bf16):
                out = net(x)
            estimates.append(denormalise_depth(out.float()[:, 0]).numpy())
    estimate = np.concatenate(estimates)
    return depth_metrics(depth[torch.from_numpy(idx)].numpy(), estimate, MAX_DEPTH_M), estimate


def train_depth(config: TrainDepthConfig, progress: Callable[[str], None] | None = None) -> dict:
    """Train (or resume), keep the best epoch by validation Huber loss; returns the summary."""
    from torch.utils.tensorboard import SummaryWriter

    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = load_depth_datasets([config.data_dir, *config.more_data_dirs])
    train_idx = np.flatnonzero(~data.is_val)
    val_idx = np.flatnonzero(data.is_val)
    if not len(train_idx) or not len(val_idx):
        raise ValueError(f"{config.data_dir} needs both training and validation courses "
                         f"(has {len(train_idx)} train and {len(val_idx)} validation frames); collect more frames")
    images = torch.from_numpy(data.images)
    depth = torch.from_numpy(data.depth)
    history = history_indices(data, config.frames_in)
    use_bf16 = config.bf16 and bf16_supported()

    # torch's stub of Module.to lacks the memory_format keyword that Module.to accepts
    net = DepthNet(config.frames_in).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    if config.init_weights is not None:
        initial, _ = load_tensors(config.init_weights, "monoavoid train-depth (a run's best.safetensors)")
        net.load_state_dict({k[4:] if k.startswith("net.") else k: v for k, v in initial.items()})
    optimizer = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=config.epochs,
                                                           eta_min=0.05 * config.learning_rate)
    state: dict[str, Any] = {"epoch": 0, "best_val_huber": float("inf"), "best_epoch": -1, "bad_epochs": 0,
                             "wall_s": 0.0, "history": []}
    checkpoint = out / "checkpoint.safetensors"
    if checkpoint.exists():
        tensors, meta = load_tensors(checkpoint, f"monoavoid train-depth --out {out}")
        changed = changed_settings(meta.get("config", {}), asdict(config), may_change=("epochs", "patience", "threads"),
                                   defaults=asdict(TrainDepthConfig()))
        if changed:
            raise ValueError(f"{checkpoint} was written with other settings ({', '.join(changed)}); "
                             "use a new --out or the same settings (only --epochs/--patience may change)")
        net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        restore_optimizer(optimizer, tensors, meta["optimizer"])
        scheduler.load_state_dict(meta["scheduler"])
        scheduler.T_max = config.epochs
        state = meta["state"]
        log.info("resumed from epoch %d", state["epoch"])
    writer = SummaryWriter(str(out / "tensorboard"))
    rng = np.random.default_rng([config.seed, state["epoch"]])
    while state["epoch"] < config.epochs and state["bad_epochs"] < config.patience:
        start = time.perf_counter()
        net.train()
        order = rng.permutation(train_idx)
        losses = []
        for first in range(0, len(order) - config.batch_size + 1, config.batch_size):
            idx = order[first : first + config.batch_size]
            flip = rng.random(len(idx)) < 0.5 if config.flip_augment else None
            x, y = _batch(images, depth, history, idx, flip)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=use_bf16):
                prediction = net(x)
            loss = F.huber_loss(prediction.float(), y, delta=1.0)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(loss.detach().item())
        scheduler.step()
        metrics, _ = evaluate_network(net, images, depth, history, val_idx, use_bf16)
        state["wall_s"] += time.perf_counter() - start
        epoch = state["epoch"]
        train_loss = float(np.mean(losses))
        writer.add_scalar("losses/train_huber", train_loss, epoch)
        writer.add_scalar("losses/val_huber", metrics["huber"], epoch)
        writer.add_scalar("eval/val_mae", metrics["mae"], epoch)
        writer.add_scalar("eval/val_mae_m_near", metrics.get("mae_m_near", float("nan")), epoch)
        writer.add_scalar("charts/learning_rate", optimizer.param_groups[0]["lr"], epoch)
        state["history"].append({"epoch": epoch, "train_huber": train_loss, "val_huber": metrics["huber"],
                                 "val_mae": metrics["mae"]})
        improved = metrics["huber"] < state["best_val_huber"]
        if improved:
            state.update(best_val_huber=metrics["huber"], best_epoch=epoch, bad_epochs=0, best_metrics=metrics)
            save_tensors(out / "best.safetensors", net.state_dict(),
                         {"config": asdict(config), "epoch": epoch, "val_metrics": metrics, "max_depth_m": MAX_DEPTH_M})
        else:
            state["bad_epochs"] += 1
        state["epoch"] = epoch + 1
        opt_tensors, opt_meta = optimizer_tensors(optimizer)
        save_tensors(checkpoint, {**{f"net.{k}": v for k, v in net.state_dict().items()}, **opt_tensors},
                     {"config": asdict(config), "optimizer": opt_meta, "scheduler": scheduler.state_dict(),
                      "state": state})
        message = (f"epoch {epoch}: train huber {train_loss:.4f}, val huber {metrics['huber']:.4f}, "
                   f"val mae {metrics['mae']:.4f}{' (best)' if improved else ''}, {state['wall_s']:.0f} s")
        log.info(message)
        if progress is not None:
            progress(message)
    writer.close()
    summary = {
        "config": asdict(config),
        "train_frames": len(train_idx),
        "val_frames": len(val_idx),
        "train_courses": len(np.unique(data.course_seed[train_idx])),
        "val_courses": len(np.unique(data.course_seed[val_idx])),
        "epochs_run": state["epoch"],
        "best_epoch": state["best_epoch"],
        "best_val_metrics": state.get("best_metrics"),
        "wall_clock_s": state["wall_s"],
        "bf16": use_bf16,
        "git_revision": git_revision(),
        "history": state["history"],
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    return summary


def _data_entry(data_dir: Path) -> dict:
    """What a sidecar says about one collect-depth folder: frames, courses, seeds, course and the command."""
    manifest = json.loads((data_dir / "manifest.json").read_text()) if (data_dir / "manifest.json").exists() else {}
    collected = manifest.get("config", {})
    course = collected.get("course", "paper")
    course_name = course.get("course", {}).get("name", "paper") if isinstance(course, dict) else course
    return {"frames": manifest.get("frames"), "courses": manifest.get("next_course"),
            "first_course_seed": collected.get("seed"), "course": course_name,
            "collect_command": f"monoavoid collect-depth --frames {manifest.get('frames')} --seed "
                               f"{collected.get('seed')} --out {data_dir} --course {course_name}"}


def export_depth_weights(run_dir: str | Path, dest: str | Path, eval_json: str | Path | None = None,
                         data_dir: str | Path | None = None) -> Path:
    """Copy a run's best weights to `dest` with a sidecar: config, data seeds and sizes, epochs, wall-clock,
    validation metrics, fresh-seed metrics (eval_json), git revision, machine."""
    import platform

    run_dir = Path(run_dir)
    tensors, best_meta = load_tensors(run_dir / "best.safetensors", f"monoavoid train-depth --out {run_dir}")
    summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    checkpoint_meta = json.loads((run_dir / "checkpoint.json").read_text())
    data_dirs = [Path(data_dir)] if data_dir else [Path(best_meta["config"]["data_dir"]),
                                                  *map(Path, best_meta["config"].get("more_data_dirs", ()))]
    data = [_data_entry(d) for d in data_dirs]
    sidecar = {
        "model": "DepthNet (paper Table 1)",
        "config": best_meta["config"],
        "max_depth_m": best_meta.get("max_depth_m", MAX_DEPTH_M),
        "normalisation": "image uint8 -> x / 127.5 - 1; depth metres clipped to [0, 30] -> d / 15 - 1",
        "best_epoch": best_meta["epoch"],
        "epochs_run": checkpoint_meta["state"]["epoch"],
        "wall_clock_s": checkpoint_meta["state"]["wall_s"],
        "validation_metrics": best_meta["val_metrics"],
        "data": data[0] if len(data) == 1 else data,
        "init_weights": best_meta["config"].get("init_weights"),
        "train_frames": summary.get("train_frames"),
        "val_frames": summary.get("val_frames"),
        "history": checkpoint_meta["state"]["history"],
        "git_revision": git_revision(),
        "machine": {"cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
                    "threads": best_meta["config"]["threads"]},
    }
    if eval_json is not None:
        sidecar["fresh_seed_metrics"] = json.loads(Path(eval_json).read_text())["metrics"]
    return save_tensors(dest, tensors, sidecar)
