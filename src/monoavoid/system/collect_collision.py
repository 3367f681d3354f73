"""`monoavoid collect-collision`: fly a pilot with no predictor and store, per step, the 160-vector the pilot
saw, the paper action it chose and whether that step ended in a collision (format: `safety.data`); or, with
`--system`, fly a hybrid with its predictor and store what the safety layer needs (system/closed_loop.py).

Shards of `episodes_per_shard` consecutive course seeds are written atomically by spawned workers, each of which
builds its env and pilot once (`make_system`) and flies its episodes through `rollout`; a rerun with the same
settings skips shards already on disk, so an interrupted collection resumes.

`--explore P` (the pilot alone) replaces the pilot's action by a uniformly random paper action on a fraction P of
the steps (`ExploringPilot`), so that the data shows what the actions the pilot would not have chosen lead to:
a shield's ratings of them (docs/safety.md, "A shield before the expert") are otherwise extrapolation.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from monoavoid.features import feature_vector
from monoavoid.registry import DEFAULT_POLICY, weights_path
from monoavoid.safety.data import load_collision_data, shard_name, shard_ok, track_half_width_of
from monoavoid.sim.actions import PaperAction, nearest_paper_action, paper_velocity_action
from monoavoid.sim.courses import course_path, course_values
from monoavoid.sim.rollout import rollout
from monoavoid.sim.wrappers import depth_key
from monoavoid.system.closed_loop import fly_hybrid_and_record
from monoavoid.system.systems import (
    DEPTHS,
    HYBRID_OPTIONS,
    RECORDED_SINCE,
    HybridOptions,
    SystemConfig,
    depth_weights_for,
    make_system,
    predictor_for,
    unused_settings,
)
from monoavoid.system.workers import check_backend, run_tasks
from monoavoid.weights_io import WEIGHTS_ROLES, differing_weights, read_json, weights_digests

log = logging.getLogger(__name__)
MANIFEST = "manifest.json"
FORMAT_VERSION = 1
PILOTS = ("rl", "straight")
HYBRIDS = ("hybrid-expert", "hybrid-astar", "expert-only")


@dataclass(frozen=True)
class CollectCollisionConfig(HybridOptions):
    """The hybrid's options (`HybridOptions`) apply with `hybrid` only: the hybrid flown is the one to be guarded."""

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
    course: str = "paper"
    """The course flown: a shipped course name or a .toml course file."""
    backend: str = "local"
    """Where the workers run: "local" (spawned processes) or "ray" (Ray actors; docs/ray.md)."""
    address: str | None = None
    """--backend ray: the cluster to join (None: start a local Ray)."""
    hybrid: str | None = None
    """None: the pilot flies alone (the paper's data). "hybrid-expert", "hybrid-astar" or "expert-only": that
    system flies, its predictor (`collision_weights`) guarding its nominal pilot (which sets `pilot`), and the
    shards also hold who flew and the nominal pilot's intended action (system/closed_loop.py)."""
    collision_weights: str | None = None
    """The predictor guarding the hybrid (default: the one trained beside its nominal pilot,
    `registry.default_predictor`)."""
    counterfactual: bool = False
    """With a hybrid: also label the censored steps by flying the nominal pilot from a snapshot."""
    label_every: int = 1
    """With counterfactual labels: of each activation's contingency-flown steps, fly every k-th only (the first
    always; the steps before a hand-over share its flight anyway); the others are left out of training
    (system/closed_loop.py)."""
    explore: float = 0.0
    """The pilot alone: the fraction of steps on which a uniformly random paper action replaces the pilot's
    (`ExploringPilot`, drawn from the course seed); 0: the pilot's own actions, the paper's data."""

    def __post_init__(self) -> None:
        check_backend(self.backend, self.address)
        course_path(self.course)  # a missing course is refused before any folder or manifest is written
        if self.hybrid is not None:
            if self.hybrid not in HYBRIDS:
                raise ValueError(f"hybrid must be one of {', '.join(HYBRIDS)}, got {self.hybrid!r}")
            object.__setattr__(self, "pilot", SystemConfig(system=self.hybrid).nominal)
        elif self.counterfactual or self.collision_weights is not None:
            raise ValueError("counterfactual labels and collision_weights need a hybrid to fly (--system)")
        elif self.hybrid_options() != HybridOptions().hybrid_options():
            raise ValueError(f"{', '.join(HYBRID_OPTIONS)} set how a hybrid flies: they need --system")
        if self.pilot not in PILOTS:
            raise ValueError(f"pilot must be one of {', '.join(PILOTS)}, got {self.pilot!r}")
        if self.depth not in DEPTHS:
            raise ValueError(f"depth must be 'true' or 'estimated', got {self.depth!r}")
        if self.episodes < 1 or self.workers < 1 or self.episodes_per_shard < 1:
            raise ValueError("episodes, workers and episodes_per_shard must all be >= 1")
        if self.label_every < 1 or (self.label_every > 1 and not self.counterfactual):
            raise ValueError(f"label_every (every k-th contingency step of an activation flown) must be >= 1 and "
                             f"needs counterfactual labels (--counterfactual), got {self.label_every}")
        if not (math.isfinite(self.explore) and 0.0 <= self.explore < 1.0):
            raise ValueError(f"explore (the fraction of steps flown by a random action) must lie in [0, 1), got "
                             f"{self.explore}")
        if self.explore and self.hybrid is not None:
            raise ValueError("explore is for the pilot flying alone; a hybrid's data (--system) is its own flights")
        if self.hybrid is not None:
            _ = self.system  # the hybrid's options are checked here, before any folder is made

    @property
    def system(self) -> SystemConfig:
        """The system that flies: the pilot alone (no predictor, no contingency), or the hybrid."""
        if self.hybrid is not None:
            return SystemConfig(system=self.hybrid, depth=self.depth, policy_weights=self.policy_weights,
                                depth_weights=self.depth_weights, collision_weights=self.collision_weights,
                                course=self.course, shield="off", **self.hybrid_options())  # closed_loop labels none
        return SystemConfig(system=self.pilot, depth=self.depth, policy_weights=self.policy_weights,
                            depth_weights=self.depth_weights, course=self.course)


EXPLORE_STREAM = 73_011
"""The exploration draws' own random stream beside the course seed (which also draws the course)."""


class ExploringPilot:
    """`pilot`, with a uniformly random paper action in place of its own on a fraction `explore` of the steps,
    drawn from the course seed (a collection is reproducible). The pilot is asked every step, so a pilot that
    remembers earlier frames sees each one; `explored` says, per step of the episode, which were random."""

    def __init__(self, pilot: Any, explore: float) -> None:
        self.pilot = pilot
        self.explore = explore
        self.rng = np.random.default_rng(EXPLORE_STREAM)
        self.explored: list[bool] = []

    def reset(self, seed: int | None = None) -> None:
        self.pilot.reset(seed)
        self.rng = np.random.default_rng([EXPLORE_STREAM, 0 if seed is None else seed])
        self.explored = []

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        action = self.pilot.act(obs)
        explored = bool(self.rng.random() < self.explore)
        self.explored.append(explored)
        if explored:
            return paper_velocity_action(int(self.rng.integers(len(PaperAction))))
        return action


def fly_and_record(env: Any, pilot: Any, seed: int, key: str) -> dict[str, np.ndarray]:
    """One episode of `pilot` on course `seed`: per-step features, actions flown, collision flags and (0 unless
    `pilot` is an ExploringPilot) which actions were random."""
    features, actions, half_widths = [], [], []

    def record(obs: dict[str, np.ndarray], action: np.ndarray, controller: str) -> None:
        features.append(feature_vector(obs[key], obs["kinematics"]))
        actions.append(nearest_paper_action(action))
        half_widths.append(track_half_width_of(obs))

    row = rollout(env, pilot, seed, on_step=record)
    n = len(actions)
    explored = np.asarray(getattr(pilot, "explored", np.zeros(n, bool)), bool)
    collided = np.zeros(n, bool)
    collided[-1] = row["outcome"] == "collision"
    return {"features": np.asarray(features, np.float32), "actions": np.asarray(actions, np.int8),
            "track_half_width": np.asarray(half_widths, np.float32), "collided": collided,
            "episode": np.full(n, seed, np.int64), "step": np.arange(n, dtype=np.int32),
            "explored": explored, "outcome": np.array([row["outcome"]])}


def _build(config: CollectCollisionConfig) -> tuple[Any, Any, CollectCollisionConfig]:
    """A worker's state (`workers.run_tasks`): the pilot alone and its env, built once."""
    env, pilot = make_system(config.system)
    if config.explore:
        pilot = ExploringPilot(pilot, config.explore)
    return env, pilot, config


def _collect_shard(state: tuple[Any, Any, CollectCollisionConfig], index: int) -> dict[str, np.ndarray]:
    """A worker's task: fly shard `index`'s episodes; the arrays go back to the driver, which writes the shard
    (so that a worker on another machine of a Ray cluster writes nothing there)."""
    env, pilot, config = state
    first = config.seed + index * config.episodes_per_shard
    last = min(config.seed + config.episodes, first + config.episodes_per_shard)
    key = depth_key(config.depth)
    if config.hybrid is not None:
        episodes = [fly_hybrid_and_record(env, pilot, seed, key, config.counterfactual,
                                          label_every=config.label_every) for seed in range(first, last)]
    else:
        episodes = [fly_and_record(env, pilot, seed, key) for seed in range(first, last)]
    return {name: np.concatenate([e[name] for e in episodes]) for name in episodes[0]}


def _write_shard(out: Path, index: int, arrays: dict[str, np.ndarray]) -> None:
    """Shard `index`, atomically (a killed run leaves a .tmp, never a half shard)."""
    tmp = out / (shard_name(index) + ".tmp")
    with open(tmp, "wb") as handle:
        np.savez(handle, **arrays)  # type: ignore[arg-type]  # numpy's stub reads **arrays as allow_pickle
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, out / shard_name(index))


def _episodes_in(config: CollectCollisionConfig, index: int) -> int:
    first = index * config.episodes_per_shard
    return min(config.episodes, first + config.episodes_per_shard) - first


def _resolved(config: CollectCollisionConfig) -> dict:
    """The config with default weights spelled out, so that "shipped" and its path compare equal."""
    values = asdict(config)
    policy = weights_path(config.policy_weights or DEFAULT_POLICY[config.depth])
    values["policy_weights"] = str(policy.resolve()) if config.pilot == "rl" else None
    depth = depth_weights_for(config.system)
    values["depth_weights"] = str(weights_path(depth).resolve()) if depth is not None else None
    values["collision_weights"] = (str(weights_path(config.collision_weights or predictor_for(config.system))
                                       .resolve()) if config.hybrid is not None else None)
    return values


def _check_manifest(out: Path, config: CollectCollisionConfig) -> None:
    path = out / MANIFEST
    resolved = _resolved(config)
    digests = weights_digests({role: resolved[f"{role}_weights"] for role in ("policy", "depth", "collision")})
    wanted: dict[str, Any] = {"version": FORMAT_VERSION, "config": resolved, "weights_sha256": digests,
                              "course_config": course_values(config.course)}
    if path.exists():
        previous = read_json(path, "restore it, or collect into a new folder")
        previous.setdefault("config", {}).setdefault("course", "paper")  # older folders flew the paper's course
        for key, before in (("hybrid", None), ("collision_weights", None), ("counterfactual", False),
                            ("label_every", 1), ("explore", 0.0),
                            *{**HybridOptions().hybrid_options(), **RECORDED_SINCE}.items()):
            previous["config"].setdefault(key, before)  # older folders: the pilot alone, a hybrid at its defaults
        # The hybrid's options are compared only where a hybrid flew and reads them (a pilot-alone folder recorded
        # the expert default of its day, and flew no expert).
        unused = set(HYBRID_OPTIONS) if config.hybrid is None else unused_settings(config.hybrid) & set(HYBRID_OPTIONS)
        # Since digests are kept the networks are compared by content, not path (a folder moved or copied to
        # another checkout resumes); older manifests compare the paths.
        if previous.get("weights_sha256") is not None:
            unused |= {f"{role}_weights" for role in WEIGHTS_ROLES}
        for key in ("pilot", "seed", "depth", "episodes_per_shard", "policy_weights", "depth_weights", "course",
                    "hybrid", "collision_weights", "counterfactual", "label_every", "explore", *HYBRID_OPTIONS):
            if key not in unused and previous["config"].get(key) != wanted["config"][key]:
                raise ValueError(f"{out} was collected with {key}={previous['config'].get(key)!r}, not "
                                 f"{wanted['config'][key]!r}; resume with the same settings or collect into a new "
                                 "folder")
        if previous.get("course_config", wanted["course_config"]) != wanted["course_config"]:
            raise ValueError(f"{out} was collected on course {config.course!r} with other values (its file has "
                             "changed since); restore the file, or collect into a new folder")
        other = differing_weights(previous.get("weights_sha256"), digests)
        if other:
            raise ValueError(f"{out} was collected with other {', '.join(other)} weights (" + "; ".join(
                f"{r}_weights: {previous['config'].get(f'{r}_weights')} then, {resolved[f'{r}_weights']} now"
                for r in other)
                + "; a file of the same name retrained, or another file); collect into a new folder")
    tmp = path.with_name(MANIFEST + ".tmp")
    tmp.write_text(json.dumps(wanted, indent=2))
    os.replace(tmp, path)


def _refuse_extra_shards(out: Path, shards: int, episodes: int) -> None:
    """A folder is read whole (`load_collision_data` reads every shard), so shards past `episodes` (left by an
    earlier, longer collection) would be trained on unseen: refuse rather than mix them in."""
    extra = sorted(p.name for p in out.glob("shard_*.npz") if int(p.stem.split("_")[1]) >= shards)
    if extra:
        raise ValueError(f"{out} holds {len(extra)} shard(s) past --episodes {episodes} ({extra[0]}...): it was "
                         f"collected with more episodes; resume with at least as many, or collect into a new folder")


def collect_collision(config: CollectCollisionConfig, progress: Callable[[int, int], None] | None = None) -> dict:
    """Collect (or resume) all shards; returns {"episodes", "frames", "positive_frames", "collisions"}."""
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _check_manifest(out, config)
    shards = -(-config.episodes // config.episodes_per_shard)
    _refuse_extra_shards(out, shards, config.episodes)
    # A shard counts as done only if it holds every episode it should: a collection grown from --episodes 15 to
    # 20 re-flies the short last shard (whose episodes are the same course seeds, so the data are a fresh run's).
    todo = [i for i in range(shards) if not shard_ok(out / shard_name(i), _episodes_in(config, i))]
    log.info("%d of %d shards to collect in %s", len(todo), shards, out)
    done = shards - len(todo)
    failed: list[str] = []

    def shard_done(index: int, result: dict[str, np.ndarray] | None, error: str | None) -> None:
        nonlocal done
        if result is None:
            failed.append(f"{shard_name(index)}: {(error or '').strip().splitlines()[-1:]}")
            return
        _write_shard(out, index, result)
        done += 1
        if progress is not None:
            progress(done, shards)

    make_system(config.system)[0].close()  # loads and checks every weights file once, here
    run_tasks(_build, (config,), _collect_shard, todo, config.workers, shard_done, config.backend, config.address)
    if failed:
        raise RuntimeError(f"{len(failed)} shard(s) failed twice ({'; '.join(failed)}); rerun the same command "
                           "to collect them (the shards on disk are kept)")
    data = load_collision_data(out)
    summary = {"episodes": data.episodes, "frames": len(data.labels), "positive_frames": int(data.labels.sum()),
               "collisions": int(data.collided.sum())}
    if config.counterfactual:  # what the safety layer trains on: failures, counterfactual where censored
        labelled = load_collision_data(out, labels="failure", counterfactual=True)
        summary["failure_positive_frames"] = int((labelled.labels & labelled.known).sum())
        summary["unlabelled_frames"] = int((~labelled.known).sum())
    return summary
