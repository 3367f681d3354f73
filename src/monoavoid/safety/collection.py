"""`monoavoid collect-collision`: fly a pilot with no predictor and store, per step, the 160-vector the pilot
saw, the paper action it chose and whether that step ended in a collision.

Shards of `episodes_per_shard` consecutive course seeds are written atomically by spawned workers; a rerun
with the same settings skips shards already on disk, so an interrupted collection resumes. Labels are made
at load time (`labels.episode_labels`), so the horizon can change without recollecting.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from monoavoid.policy.features import feature_vector
from monoavoid.safety.labels import HORIZON_STEPS, episode_labels
from monoavoid.sim.actions import nearest_paper_action

log = logging.getLogger(__name__)
MANIFEST = "manifest.json"
FORMAT_VERSION = 1
PILOTS = ("rl", "straight")
SOURCE_SHIFT = 40  # episode ids of the n-th folder loaded together are course seed + (n << 40)


@dataclass(frozen=True)
class CollectCollisionConfig:
    pilot: str = "rl"
    """"rl" (the shipped Rainbow policy for the depth mode) or "straight" (3 m/s forward)."""
    episodes: int = 1000
    seed: int = 0
    out_dir: str = "data/collision_rl"
    depth: str = "estimated"
    """Depth the pilot and the stored features read: "estimated" (the depth CNN) or "true"."""
    workers: int = 2
    episodes_per_shard: int = 10
    policy_weights: str | None = None
    depth_weights: str | None = None

    def __post_init__(self) -> None:
        if self.pilot not in PILOTS:
            raise ValueError(f"pilot must be one of {', '.join(PILOTS)}, got {self.pilot!r}")
        if self.depth not in ("true", "estimated"):
            raise ValueError(f"depth must be 'true' or 'estimated', got {self.depth!r}")
        if self.episodes < 1 or self.workers < 1 or self.episodes_per_shard < 1:
            raise ValueError("episodes, workers and episodes_per_shard must all be >= 1")


def build_collection_env_and_pilot(config: CollectCollisionConfig):
    """The env (with the depth CNN when `depth="estimated"`) and the pilot that flies it, with no predictor."""
    from monoavoid.sim.env import StreetCourseEnv
    from monoavoid.sim.pilots import StraightPilot
    from monoavoid.sim.wrappers import depth_key

    env = StreetCourseEnv()
    if config.depth == "estimated":
        from monoavoid.perception.estimator import with_estimated_depth

        env = with_estimated_depth(env, config.depth_weights)
    key = depth_key(config.depth)
    if config.pilot == "straight":
        return env, StraightPilot(), key
    from monoavoid.policy.pilot import RLPilot, default_policy_weights

    return env, RLPilot(config.policy_weights or default_policy_weights(config.depth), depth_key=key), key


def fly_and_record(env, pilot, seed: int, depth_key: str) -> dict[str, np.ndarray]:
    """One episode of `pilot` on course `seed`: per-step features, actions and collision flags."""
    obs, _ = env.reset(seed=seed)
    pilot.reset(seed)
    features, actions = [], []
    while True:
        action = pilot.act(obs)
        features.append(feature_vector(obs[depth_key], obs["kinematics"]))
        actions.append(nearest_paper_action(action))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    n = len(actions)
    collided = np.zeros(n, bool)
    collided[-1] = info["outcome"] == "collision"
    return {"features": np.asarray(features, np.float32), "actions": np.asarray(actions, np.int8),
            "collided": collided, "episode": np.full(n, seed, np.int64), "step": np.arange(n, dtype=np.int32),
            "outcome": np.array([info["outcome"]])}


_WORKER: dict = {}


def _init_worker(config: CollectCollisionConfig) -> None:
    import torch

    import monoavoid  # noqa: F401 - GL backend

    torch.set_num_threads(1)
    env, pilot, key = build_collection_env_and_pilot(config)
    _WORKER.update(env=env, pilot=pilot, key=key, config=config)


def _shard_name(index: int) -> str:
    return f"shard_{index:05d}.npz"


def _collect_shard(index: int) -> tuple[int, int, int]:
    config: CollectCollisionConfig = _WORKER["config"]
    first = config.seed + index * config.episodes_per_shard
    last = min(config.seed + config.episodes, first + config.episodes_per_shard)
    episodes = [fly_and_record(_WORKER["env"], _WORKER["pilot"], seed, _WORKER["key"]) for seed in range(first, last)]
    arrays = {key: np.concatenate([e[key] for e in episodes]) for key in episodes[0]}
    out = Path(config.out_dir)
    tmp = out / (_shard_name(index) + ".tmp")
    with open(tmp, "wb") as handle:
        np.savez(handle, **arrays)
    os.replace(tmp, out / _shard_name(index))
    return index, len(arrays["actions"]), int(arrays["collided"].sum())


def _resolved(config: CollectCollisionConfig) -> dict:
    """The config with default weights spelled out, so that "shipped" and its path compare equal."""
    from monoavoid.perception.estimator import shipped_depth_weights
    from monoavoid.policy.pilot import default_policy_weights

    values = asdict(config)
    policy = config.policy_weights or default_policy_weights(config.depth)
    values["policy_weights"] = str(Path(policy).resolve()) if config.pilot == "rl" else None
    values["depth_weights"] = (str(Path(config.depth_weights or shipped_depth_weights()).resolve())
                               if config.depth == "estimated" else None)
    return values


def _check_manifest(out: Path, config: CollectCollisionConfig) -> None:
    path = out / MANIFEST
    wanted = {"version": FORMAT_VERSION, "config": _resolved(config)}
    if path.exists():
        previous = json.loads(path.read_text())
        for key in ("pilot", "seed", "depth", "episodes_per_shard", "policy_weights", "depth_weights"):
            if previous.get("config", {}).get(key) != wanted["config"][key]:
                raise ValueError(f"{out} was collected with {key}={previous.get('config', {}).get(key)!r}, not "
                                 f"{wanted['config'][key]!r}; resume with the same settings or collect into a new folder")
    tmp = path.with_name(MANIFEST + ".tmp")
    tmp.write_text(json.dumps(wanted, indent=2))
    os.replace(tmp, path)


def collect_collision(config: CollectCollisionConfig, progress: Callable[[int, int], None] | None = None) -> dict:
    """Collect (or resume) all shards; returns {"episodes", "frames", "positive_frames", "collisions"}."""
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _check_manifest(out, config)
    shards = -(-config.episodes // config.episodes_per_shard)
    todo = [i for i in range(shards) if not _shard_ok(out / _shard_name(i))]
    log.info("%d of %d shards to collect in %s", len(todo), shards, out)
    done = shards - len(todo)
    if todo:
        workers = min(config.workers, len(todo))
        context = mp.get_context("spawn")
        with context.Pool(workers, initializer=_init_worker, initargs=(config,)) as pool:
            for _ in pool.imap_unordered(_collect_shard, todo):
                done += 1
                if progress is not None:
                    progress(done, shards)
    data = load_collision_data(out)
    return {"episodes": data.episodes, "frames": len(data.labels), "positive_frames": int(data.labels.sum()),
            "collisions": int(data.collided.sum())}


def _shard_ok(path: Path) -> bool:
    if not path.exists():
        return False
    try:
        with np.load(path) as shard:
            return "features" in shard and len(shard["features"]) > 0
    except (OSError, ValueError, EOFError):
        return False


@dataclass
class CollisionData:
    features: np.ndarray  # [N, 160] float32
    actions: np.ndarray  # [N] int64 paper action index
    collided: np.ndarray  # [N] bool: this step ended in a collision
    episode: np.ndarray  # [N] episode id: course seed + (index of the source folder << 40), unique across folders
    step: np.ndarray  # [N]
    labels: np.ndarray  # [N] bool: collision within the horizon
    outcomes: dict[int, str]  # episode id -> outcome

    @property
    def episodes(self) -> int:
        return len(self.outcomes)

    def subset(self, mask: np.ndarray) -> CollisionData:
        seeds = set(np.unique(self.episode[mask]).tolist())
        return CollisionData(self.features[mask], self.actions[mask], self.collided[mask], self.episode[mask],
                             self.step[mask], self.labels[mask], {s: o for s, o in self.outcomes.items() if s in seeds})


def load_collision_data(*dirs: str | Path, horizon: int = HORIZON_STEPS) -> CollisionData:
    """All shards of one or more `collect-collision` folders, with labels for `horizon`."""
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("features", "actions", "collided", "episode", "step")}
    outcomes: dict[int, str] = {}
    for source, folder in enumerate(dirs):
        folder = Path(folder)
        files = sorted(folder.glob("shard_*.npz"))
        if not files:
            raise FileNotFoundError(f"no collision shards in {folder}; make them with "
                                    f"`monoavoid collect-collision --pilot rl|straight --out {folder}`")
        for file in files:
            with np.load(file) as shard:
                for key in parts:
                    parts[key].append(shard[key])
                parts["episode"][-1] = parts["episode"][-1] + (source << SOURCE_SHIFT)
                episode = parts["episode"][-1]
                starts = np.flatnonzero(np.r_[True, np.diff(episode) != 0])
                for seed, outcome in zip(episode[starts], shard["outcome"]):
                    outcomes[int(seed)] = str(outcome)
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    labels = episode_labels(arrays["collided"], arrays["episode"], horizon)
    return CollisionData(arrays["features"], arrays["actions"].astype(np.int64), arrays["collided"].astype(bool),
                         arrays["episode"], arrays["step"], labels, outcomes)
