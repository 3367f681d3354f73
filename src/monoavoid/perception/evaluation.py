"""`monoavoid eval-depth` and `monoavoid depth-figure`: the depth CNN on courses from a fresh seed."""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from monoavoid.figures import pyplot, save_figure
from monoavoid.perception.collection import CollectConfig, fly_course
from monoavoid.perception.estimator import DepthEstimator
from monoavoid.perception.metrics import depth_metrics
from monoavoid.sim.env import StreetCourseEnv
from monoavoid.weights_io import atomic_write_text

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvalDepthConfig:
    frames: int = 1405
    """Frames to evaluate (default: the size of the paper's 10 % validation split)."""
    seed: int = 1_000_000
    """First course seed; pick one never used for training (training data uses seeds 0..~200)."""
    weights: str | None = None
    """Weights file (default: the shipped src/monoavoid/weights/depth.safetensors)."""
    precision: str = "auto"
    course: str = "paper"
    """The course whose frames are scored: a shipped course name or a .toml course file."""


def collect_eval_frames(frames: int, seed: int, frames_in: int = 1, course: str = "paper") -> dict[str, np.ndarray]:
    """Fly fresh courses (seed, seed + 1, ...) with the collection pilot; images and true depth in memory.

    `stack` (frames, frames_in) indexes each frame's history in `images` (see `training.history_indices`)."""
    from monoavoid.perception.collection import DepthDataset
    from monoavoid.perception.training import history_indices

    config = CollectConfig(frames=frames, seed=seed, clip_len=max(4, frames_in), clip_every=12, course=course)
    env = StreetCourseEnv(course=course)
    parts: dict[str, list[np.ndarray]] = {"images": [], "depth": [], "steps": [], "course_seed": []}
    try:
        index = 0
        while sum(len(i) for i in parts["images"]) < frames:
            kept = fly_course(env, seed + index, config)
            for key in ("images", "depth", "steps"):
                parts[key].append(kept[key])
            parts["course_seed"].append(np.full(len(kept["steps"]), seed + index))
            index += 1
    finally:
        env.close()
    data = DepthDataset(is_val=np.zeros(0, bool), **{k: np.concatenate(v) for k, v in parts.items()})
    return {"images": data.images, "depth": data.depth[:frames], "stack": history_indices(data, frames_in)[:frames],
            "courses": np.array(index)}


def evaluate_depth(config: EvalDepthConfig, json_path: str | Path | None = None) -> dict:
    estimator = DepthEstimator(config.weights, precision=config.precision)
    data = collect_eval_frames(config.frames, config.seed, estimator.frames_in, config.course)
    estimates = []
    for start in range(0, config.frames, 64):
        stack = data["stack"][start : start + 64]
        batch = data["images"][stack]  # [B, b, H, W, 3]
        batch = np.concatenate(list(batch.transpose(1, 0, 2, 3, 4)), axis=-1)  # oldest first on channels
        estimates.append(estimator(batch))
    metrics = depth_metrics(data["depth"], np.concatenate(estimates), estimator.max_depth_m)
    result = {"metrics": metrics, **metrics, "config": asdict(config), "courses": int(data["courses"]),
              "weights": str(estimator.path), "bf16": estimator.use_bf16}
    if json_path is not None:
        atomic_write_text(Path(json_path), json.dumps(result, indent=2))
    return result


def depth_figure(path: str | Path, seed: int = 2_000_000, frames: int = 4, weights: str | None = None) -> Path:
    """The paper's Figure 2 for a few fresh frames: RGB, full-resolution true depth, 9x16 true, 9x16 estimated."""
    plt = pyplot()

    from monoavoid.sim.pilots import DepthDodgePilot

    estimator = DepthEstimator(weights)
    if estimator.frames_in != 1:
        raise ValueError("depth_figure draws single-frame models only")
    env = StreetCourseEnv()
    rows = []
    try:
        for i in range(frames):
            obs, _ = env.reset(seed=seed + i)
            pilot = DepthDodgePilot(env.config)
            for _ in range(40 + 25 * i):  # different distances to the cars
                obs, _, terminated, truncated, _ = env.step(pilot.act(obs))
                if terminated or truncated:
                    obs, _ = env.reset(seed=seed + i)
            rows.append((obs["image"], env.full_depth(), obs["depth"], estimator(obs["image"][None])[0]))
    finally:
        env.close()
    vmax = estimator.max_depth_m
    fig, axes = plt.subplots(frames, 4, figsize=(13, 2.1 * frames))
    axes = np.atleast_2d(axes)
    titles = ("RGB input", "true depth, full resolution", "true depth, 9x16 min-pooled", "estimated depth, 9x16")
    for r, (image, full, pooled, estimate) in enumerate(rows):
        for c, picture in enumerate((image, full, pooled, estimate)):
            ax = axes[r, c]
            if c == 0:
                ax.imshow(picture)
            else:
                ax.imshow(picture, cmap="gray", vmin=0, vmax=vmax, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(titles[c], fontsize=9)
    fig.suptitle(f"Depth CNN on fresh courses (seeds {seed}..{seed + frames - 1}); darker = closer, 0-{vmax:.0f} m",
                 fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)
