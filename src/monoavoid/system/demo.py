"""`monoavoid demo`: fly one course with a system; write a video (camera | depth map | chase view, with who is
in control), a top-down plot and a JSON summary."""

from __future__ import annotations

import json
import logging
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from monoavoid.sim.courses import course_values
from monoavoid.sim.rollout import rollout
from monoavoid.sim.wrappers import depth_key
from monoavoid.system.plots import plot_controlled_episodes
from monoavoid.system.systems import SystemConfig, make_system
from monoavoid.system.video import write_video
from monoavoid.weights_io import atomic_write_text

log = logging.getLogger(__name__)
PANEL = (288, 512)


@dataclass(frozen=True)
class DemoConfig:
    system: SystemConfig = SystemConfig()
    """The system to fly; the default is the paper's hybrid on the shipped defaults (policy_mix, collision_mix,
    the remembering expert, estimated depth)."""
    seed: int = 0
    """Course seed."""
    out_dir: str = "out/demo"
    video_format: str = "mp4"
    """"mp4" or "gif"."""


@dataclass(frozen=True)
class DemoResult:
    outcome: str
    steps: int
    video: Path
    plot: Path
    summary: Path


_CONTROLLER_RGB = {"contingency": (255, 170, 40), "shield": (120, 230, 120)}  # else the nominal pilot's


def _depth_panel(depth: np.ndarray, max_depth_m: float) -> np.ndarray:
    """9x16 metres -> (288, 512, 3) uint8, nearest-neighbour blocks, dark = near (as the paper's Figure 2)."""
    grey = (np.clip(depth / max_depth_m, 0, 1) * 255).astype(np.uint8)
    block = np.repeat(np.repeat(grey, PANEL[0] // depth.shape[0], 0), PANEL[1] // depth.shape[1], 1)
    return np.repeat(block[..., None], 3, axis=2)


def _label(image: np.ndarray, lines: list[tuple[str, tuple[int, int, int]]]) -> np.ndarray:
    from PIL import Image, ImageDraw

    picture = Image.fromarray(image)
    draw = ImageDraw.Draw(picture)
    y = 6
    for text, colour in lines:
        draw.rectangle([4, y - 2, 8 + 7 * len(text), y + 13], fill=(0, 0, 0))
        draw.text((7, y), text, fill=colour)
        y += 18
    return np.asarray(picture)


def run_demo(config: DemoConfig) -> DemoResult:
    if config.video_format not in ("mp4", "gif"):
        raise ValueError(f"video_format must be 'mp4' or 'gif', got {config.video_format!r}")
    env, pilot = make_system(config.system, render_mode="rgb_array")
    name, depth_mode = config.system.system, config.system.depth
    unwrapped = env.unwrapped
    key = depth_key(depth_mode)
    frames: list[np.ndarray] = []
    max_depth = unwrapped.config.camera.max_depth_m

    def record_frame(obs: dict[str, np.ndarray], action: np.ndarray, controller: str) -> None:
        """A frame of what the pilot saw and who flew, each step (before the env steps)."""
        hybrid = getattr(pilot, "log", None)
        p = hybrid.probability[-1] if hybrid is not None and hybrid.probability else float("nan")
        view = env.render()  # (288, 1024, 3): camera x2 | chase
        camera = _label(view[:, :512].copy(), [
            (f"in control: {controller}", _CONTROLLER_RGB.get(controller, (120, 230, 255))),
            (f"P(collision) {p:.2f}" if np.isfinite(p) else "P(collision) -", (255, 255, 255)),
            (f"x {unwrapped.data.qpos[0]:5.1f} m  y {unwrapped.data.qpos[1]:+.2f} m", (255, 255, 255)),
        ])
        depth = _label(_depth_panel(obs[key], max_depth), [(f"{depth_mode} depth 9x16 (dark = near)", (255, 255, 255))])
        frames.append(np.concatenate([camera, depth, view[:, 512:]], axis=1))

    try:
        row = rollout(env, pilot, config.seed, record=True, on_step=record_frame)
    finally:
        env.close()
    out = Path(config.out_dir)
    # The course is in the names (the shipped paper street keeps the names of before), so demos of one seed on
    # two courses do not overwrite each other: a shipped name, or a course file's stem (never a path).
    course = re.sub(r"[^\w.-]+", "_", Path(config.system.course).stem)
    on = "" if config.system.course == "paper" else f"_{course}"
    stem = f"demo_{name}{on}_{depth_mode}_seed{config.seed}"
    video = write_video(frames, out / f"{stem}.{config.video_format}")
    plot = plot_controlled_episodes([row], unwrapped.config.course, out / f"{stem}_topdown.png",
                                    title=f"{name}, {depth_mode} depth" + (f", {course}" if on else ""))
    summary = out / f"{stem}.json"
    public = {k: v for k, v in row.items() if k not in ("xy", "controllers", "cars")}
    atomic_write_text(summary, json.dumps({**public, "system": name, "depth": depth_mode, "frames": len(frames),
                                           "system_config": asdict(config.system),
                                           "course_config": course_values(config.system.course)}, indent=2))
    log.info("demo %s", public)
    return DemoResult(row["outcome"], row["steps"], video, plot, summary)
