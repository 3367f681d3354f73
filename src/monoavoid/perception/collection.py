"""`monoavoid collect-depth`: (RGB image, 9x16 true depth) pairs from varied flights through seeded courses.

The paper piloted by hand. Here a `WeavingPilot` (the scripted dodger with a random clearance - near passes
included - lateral weaving, speed changes and small heading changes, all drawn per course) flies course
seeds S, S+1, ...; every `clip_every` steps a clip of `clip_len` consecutive 10 Hz frames is kept, so the
data spans many courses and still holds short sequences for the stacked-frames variant (`--frames-in b`).

Shards (`shard_00000.npz`, whole courses each) and `manifest.json` are written atomically; a killed run loses
at most the shard in progress and resumes from the manifest. Every 10th course goes to validation (the split
is by course seed, never by frame).
"""

from __future__ import annotations

import json
import logging
import math
import os
import zipfile
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from monoavoid.sim.actions import action_to_velocity, velocity_action
from monoavoid.sim.config import EnvConfig
from monoavoid.sim.courses import course_values
from monoavoid.sim.env import StreetCourseEnv
from monoavoid.sim.pilots import DepthDodgePilot
from monoavoid.sim.rollout import rollout

log = logging.getLogger(__name__)
MANIFEST = "manifest.json"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class CollectConfig:
    frames: int = 14048
    """Frames to store (paper: 14,048)."""
    seed: int = 0
    """First course seed; course k uses seed + k."""
    out_dir: str = "data/depth"
    shard_courses: int = 8
    """Courses per shard file."""
    clip_len: int = 4
    """Consecutive 10 Hz frames per kept clip."""
    clip_every: int = 12
    """Steps between the starts of kept clips."""
    val_every: int = 10
    """Course k goes to validation when k % val_every == val_every - 1."""
    course: str = "paper"
    """The course flown: a shipped course name or a .toml course file."""

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise ValueError(f"frames must be >= 1, got {self.frames}")
        if not 1 <= self.clip_len <= self.clip_every:
            raise ValueError(f"need 1 <= clip_len <= clip_every, got clip_len={self.clip_len}, "
                             f"clip_every={self.clip_every}")
        if self.val_every < 2:
            raise ValueError(f"val_every must be >= 2, got {self.val_every}")
        from monoavoid.sim.courses import course_path

        course_path(self.course)  # a missing course is refused here, before any worker starts


class WeavingPilot:
    """The dodging pilot with per-course random clearance, weaving, speed and heading changes."""

    def __init__(self, config: EnvConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.clearance = float(rng.uniform(0.35, 1.3))
        self.dodger = DepthDodgePilot(config, clearance_m=self.clearance)
        self.weave_amplitude = float(rng.uniform(0.0, 1.5))
        self.weave_period_s = float(rng.uniform(2.0, 6.0))
        self.base_speed = float(rng.uniform(1.5, 3.5))
        self.speed_change_prob = 0.03
        self.yaw_jitter = float(rng.uniform(0.0, 0.25))
        self.rng = rng
        self.t = 0.0
        self.speed = self.base_speed
        self.yaw_rate = 0.0

    def reset(self, seed: int | None = None) -> None:
        self.dodger.reset(seed)
        self.t = 0.0

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        forward, lateral, _ = action_to_velocity(self.dodger.act(obs))
        self.t += self.config.control_dt_s
        if self.rng.random() < self.speed_change_prob:
            self.speed = float(self.rng.uniform(0.8, 3.5))
        if self.rng.random() < 0.05:
            self.yaw_rate = float(self.rng.uniform(-self.yaw_jitter, self.yaw_jitter))
        yaw = float(obs["kinematics"][9])
        yaw_rate = self.yaw_rate - 0.8 * yaw  # wander, but keep facing down the street
        weave = (self.weave_amplitude * 2 * math.pi / self.weave_period_s
                 * math.cos(2 * math.pi * self.t / self.weave_period_s))
        forward = min(forward * self.speed / 3.0, 3.9)
        lateral = float(np.clip(lateral + weave, -2.9, 2.9))
        return velocity_action(forward, lateral, float(np.clip(yaw_rate, -0.9, 0.9)))


def fly_course(env: StreetCourseEnv, course_seed: int, config: CollectConfig) -> dict[str, np.ndarray]:
    """Fly one course and return its kept frames: images (n, H, W, 3) uint8, depth (n, 9, 16) float32, steps (n,)."""
    rng = np.random.default_rng([course_seed, 7])
    pilot = WeavingPilot(env.config, rng)
    phase = int(rng.integers(0, config.clip_every))
    images, depths, steps = [], [], []

    def keep(obs: dict[str, np.ndarray], action: np.ndarray, controller: str) -> None:
        step = len(steps_seen)
        steps_seen.append(step)
        if step >= phase and (step - phase) % config.clip_every < config.clip_len:
            images.append(obs["image"])
            depths.append(obs["depth"])
            steps.append(step)

    steps_seen: list[int] = []
    rollout(env, pilot, course_seed, on_step=keep)
    if not images:
        shape = env.observation_space["image"].shape
        assert shape is not None  # a Box's
        return {"images": np.zeros((0, *shape), np.uint8),
                "depth": np.zeros((0, *env.config.camera.depth_shape), np.float32),
                "steps": np.zeros(0, np.int32)}
    return {"images": np.stack(images), "depth": np.stack(depths), "steps": np.asarray(steps, np.int32)}


def _load_manifest(path: Path) -> dict:
    try:
        return dict(json.loads(path.read_text()))
    except (json.JSONDecodeError, UnicodeDecodeError, ValueError) as error:
        raise ValueError(f"{path} is not a valid manifest ({error}); collect into a new folder, or delete the folder "
                         "to collect it again") from error


def _read_manifest(out: Path, config: CollectConfig) -> dict:
    path = out / MANIFEST
    if not path.exists():
        return {"version": FORMAT_VERSION, "config": asdict(config), "course_config": course_values(config.course),
                "shards": [], "frames": 0, "next_course": 0}
    manifest = _load_manifest(path)
    if manifest.get("version") != FORMAT_VERSION:
        raise ValueError(f"{path} has format version {manifest.get('version')}, expected {FORMAT_VERSION}; "
                         "collect into a new folder")
    previous = dict(manifest["config"])
    previous.setdefault("course", "paper")  # collections from before course files flew the paper's course
    for key in ("seed", "clip_len", "clip_every", "val_every", "course"):
        if previous[key] != getattr(config, key):
            raise ValueError(f"{out} was collected with {key}={previous[key]}, not {getattr(config, key)}; "
                             "resume with the same settings or collect into a new folder")
    if manifest.get("course_config", course_values(config.course)) != course_values(config.course):
        raise ValueError(f"{out} was collected on course {config.course!r} with other values (its file has changed "
                         "since); restore the file, or collect into a new folder")
    return manifest


def _write_shard(out: Path, index: int, arrays: dict[str, np.ndarray]) -> str:
    name = f"shard_{index:05d}.npz"
    tmp = out / (name + ".tmp")
    with open(tmp, "wb") as handle:
        # numpy's stub: mypy cannot tell that **arrays never fills savez's allow_pickle: bool
        np.savez(handle, **arrays)  # type: ignore[arg-type]
    os.replace(tmp, out / name)
    return name


CourseFlyer = Callable[[list[int]], dict[int, dict[str, np.ndarray]]]
"""Flies the given course indices (course k is seed + k) and returns each one's `fly_course` frames; the parallel
one (system/collect_depth.py) flies them on workers, local or Ray."""


class _InProcess:
    """The default flyer: one env here, one course at a time."""

    def __init__(self, config: CollectConfig) -> None:
        self.config = config
        self.env = StreetCourseEnv(course=config.course)

    def __call__(self, courses: list[int]) -> dict[int, dict[str, np.ndarray]]:
        return {k: fly_course(self.env, self.config.seed + k, self.config) for k in courses}

    def close(self) -> None:
        self.env.close()


def collect_depth(config: CollectConfig, progress: Callable[[int, int], None] | None = None,
                  fly: CourseFlyer | None = None, batch_courses: int = 1) -> dict:
    """Collect (or resume collecting) until `config.frames` frames are stored; returns the manifest.

    `fly` (default: in this process) flies `batch_courses` courses at a time, ahead of need; the shards and the
    manifest are written here, in course order, exactly as a one-at-a-time collection writes them (a course
    flown beyond the target is dropped)."""
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    manifest = _read_manifest(out, config)
    own = None
    if fly is None:
        own = fly = _InProcess(config)
    flyer: CourseFlyer = fly
    flown: dict[int, dict[str, np.ndarray]] = {}
    buffer: dict[str, list[np.ndarray]] = {"images": [], "depth": [], "steps": [], "course_seed": [], "is_val": []}
    shards = manifest["shards"]
    if shards and shards[-1].get("truncated") and manifest["frames"] < config.frames:
        # The last shard stopped part-way through its last course (the old target was reached there): fly that
        # shard's courses again, whole, so a grown collection holds what a fresh one of this size would.
        last = shards.pop()
        manifest.update(frames=manifest["frames"] - last["frames"], next_course=last["first_course"])
    try:
        course = manifest["next_course"]
        frames = manifest["frames"]
        pending = 0
        first_course = course
        while frames + pending < config.frames:
            seed = config.seed + course
            if course not in flown:
                flown = flyer(list(range(course, course + batch_courses)))
            kept = flown.pop(course)
            n = min(len(kept["images"]), config.frames - frames - pending)
            truncated = n < len(kept["images"])
            for key in ("images", "depth", "steps"):
                buffer[key].append(kept[key][:n])
            buffer["course_seed"].append(np.full(n, seed, np.int64))
            buffer["is_val"].append(np.full(n, course % config.val_every == config.val_every - 1))
            pending += n
            course += 1
            done = frames + pending >= config.frames
            if course % config.shard_courses == 0 or done:
                arrays = {key: np.concatenate(value) for key, value in buffer.items()}
                name = _write_shard(out, len(manifest["shards"]), arrays)
                manifest["shards"].append({"file": name, "frames": pending, "first_course": first_course,
                                           "end_course": course, "truncated": truncated})
                frames += pending
                pending = 0
                manifest.update(frames=frames, next_course=course, config=asdict(config))
                tmp = out / (MANIFEST + ".tmp")
                tmp.write_text(json.dumps(manifest, indent=2))
                os.replace(tmp, out / MANIFEST)
                buffer = {key: [] for key in buffer}
                first_course = course
                log.info("wrote %s: %d frames in all", name, frames)
            if progress is not None:
                progress(frames + pending, config.frames)
    finally:
        if own is not None:
            own.close()
    return manifest


@dataclass
class DepthDataset:
    images: np.ndarray  # (N, H, W, 3) uint8
    depth: np.ndarray  # (N, 9, 16) float32 metres
    steps: np.ndarray  # (N,) step index within the course
    course_seed: np.ndarray  # (N,)
    is_val: np.ndarray  # (N,) bool

    def __len__(self) -> int:
        return len(self.images)


def load_depth_dataset(data_dir: str | Path) -> DepthDataset:
    """All shards of a collection, in order. Clear errors for a missing or incomplete folder."""
    data_dir = Path(data_dir)
    path = data_dir / MANIFEST
    if not path.exists():
        raise FileNotFoundError(f"{path} not found; collect the data with `monoavoid collect-depth --out {data_dir}`")
    manifest = _load_manifest(path)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("images", "depth", "steps", "course_seed", "is_val")}
    for shard in manifest["shards"]:
        file = data_dir / shard["file"]
        if not file.exists():
            raise FileNotFoundError(f"{file} listed in {path} is missing; "
                                    f"rerun `monoavoid collect-depth --out {data_dir}`")
        try:
            with np.load(file) as arrays:
                for key in parts:
                    parts[key].append(arrays[key])
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as error:
            raise ValueError(f"depth shard {file} is corrupt or truncated ({type(error).__name__}); collect into a "
                             f"new folder (or delete {data_dir} to collect it again)") from error
    if not parts["images"]:
        raise ValueError(f"{data_dir} holds no frames yet; run `monoavoid collect-depth --out {data_dir}`")
    return DepthDataset(**{k: np.concatenate(v) for k, v in parts.items()})
