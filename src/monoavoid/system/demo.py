"""`monoavoid demo`: fly one course and write a video (camera | chase view) and a top-down plot."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

from monoavoid.sim.env import StreetCourseEnv
from monoavoid.system.episode import run_episode
from monoavoid.system.pilots import make_pilot
from monoavoid.system.plots import plot_top_down
from monoavoid.system.video import write_video

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoConfig:
    pilot: str = "dodge"
    """Which pilot flies: "dodge" (scripted, true depth) or "straight"."""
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


def run_demo(config: DemoConfig) -> DemoResult:
    if config.video_format not in ("mp4", "gif"):
        raise ValueError(f"video_format must be 'mp4' or 'gif', got {config.video_format!r}")
    out = Path(config.out_dir)
    env = StreetCourseEnv(render_mode="rgb_array")
    try:
        pilot = make_pilot(config.pilot, env.config)
        record = run_episode(env, pilot, config.seed, record_frames=True)
    finally:
        env.close()
    video = write_video(record.frames, out / f"demo_{config.pilot}_seed{config.seed}.{config.video_format}")
    plot = plot_top_down([record], env.config.course, out / f"demo_{config.pilot}_seed{config.seed}_topdown.png",
                         title=f"{config.pilot} pilot, course seed {config.seed}: {record.outcome} in {record.steps} steps")
    summary = out / f"demo_{config.pilot}_seed{config.seed}.json"
    tmp = summary.with_suffix(".tmp")
    tmp.write_text(json.dumps({**record.summary(), "pilot": config.pilot, "layout": env.layout.to_dict() if env.layout else None}, indent=2))
    tmp.replace(summary)
    log.info("demo %s", record.summary())
    return DemoResult(record.outcome, record.steps, video, plot, summary)
