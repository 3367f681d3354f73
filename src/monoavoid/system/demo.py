"""`monoavoid demo`: fly one course with a system; write a video (camera | depth map | chase view, with who is
in control), a top-down plot and a JSON summary."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monoavoid.sim.config import CourseConfig
from monoavoid.sim.wrappers import depth_key
from monoavoid.system.evaluation import fly_episode
from monoavoid.system.plots import plot_controlled_episodes
from monoavoid.system.systems import SystemConfig, build_env, build_pilot
from monoavoid.system.video import write_video

log = logging.getLogger(__name__)
PANEL = (288, 512)


@dataclass(frozen=True)
class DemoConfig:
    system: str = "hybrid-expert"
    """Any `monoavoid evaluate --system`; the default is the paper's system (Rainbow + predictor + expert)."""
    depth: str = "estimated"
    """"estimated" (the shipped depth CNN) or "true"."""
    expert: str = "improved"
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
    system = SystemConfig(system=config.system, depth=config.depth, expert=config.expert)
    env = build_env(system)
    unwrapped = env.unwrapped
    unwrapped.render_mode = "rgb_array"
    pilot = build_pilot(system, unwrapped.config)
    key = depth_key(config.depth)
    frames: list[np.ndarray] = []
    max_depth = unwrapped.config.camera.max_depth_m

    class FrameRecorder:
        """Wraps the pilot to grab a frame of what it sees and who flies, each step."""

        @property
        def log(self):  # the harness reads who flew from the hybrid pilot's log
            return getattr(pilot, "log", None)

        def reset(self, seed=None):
            pilot.reset(seed)

        def act(self, obs):
            action = pilot.act(obs)
            hybrid = getattr(pilot, "log", None)
            who = hybrid.controller[-1] if hybrid is not None and hybrid.controller else "nominal"
            p = hybrid.probability[-1] if hybrid is not None and hybrid.probability else float("nan")
            view = unwrapped.render()  # (288, 1024, 3): camera x2 | chase
            camera = _label(view[:, :512].copy(), [
                (f"in control: {who}", (255, 170, 40) if who == "contingency" else (120, 230, 255)),
                (f"P(collision) {p:.2f}" if np.isfinite(p) else "P(collision) -", (255, 255, 255)),
                (f"x {unwrapped.data.qpos[0]:5.1f} m  y {unwrapped.data.qpos[1]:+.2f} m", (255, 255, 255)),
            ])
            depth = _label(_depth_panel(obs[key], max_depth), [(f"{config.depth} depth 9x16 (dark = near)", (255, 255, 255))])
            frames.append(np.concatenate([camera, depth, view[:, 512:]], axis=1))
            return action

    try:
        row = fly_episode(env, FrameRecorder(), config.seed, record=True)
        cars = [car.footprint() for car in unwrapped.layout.cars]
    finally:
        env.close()
    out = Path(config.out_dir)
    stem = f"demo_{config.system}_{config.depth}_seed{config.seed}"
    video = write_video(frames, out / f"{stem}.{config.video_format}")
    episode = {**row, "cars": cars}
    plot = plot_controlled_episodes([episode], CourseConfig(), out / f"{stem}_topdown.png",
                                    title=f"{config.system}, {config.depth} depth")
    summary = out / f"{stem}.json"
    public = {k: v for k, v in row.items() if k not in ("xy", "controllers")}
    summary.parent.mkdir(parents=True, exist_ok=True)
    tmp = summary.with_suffix(".tmp")
    tmp.write_text(json.dumps({**public, "system": config.system, "depth": config.depth, "frames": len(frames)}, indent=2))
    tmp.replace(summary)
    log.info("demo %s", public)
    return DemoResult(row["outcome"], row["steps"], video, plot, summary)
