"""Synthetic inputs for the tests: depth maps with obstacles in chosen columns (contingency), collision shards."""

from __future__ import annotations

import numpy as np

from monoavoid.contingency.geometry import CameraGeometry
from monoavoid.sim.config import EnvConfig

GEOMETRY = CameraGeometry.from_config(EnvConfig())


def depth_map(columns=(), distance=6.0, rows=(3, 4, 5)):
    """A 9x16 map, 30 m everywhere but `distance` in the given columns of the given rows."""
    depth = np.full((9, 16), 30.0, np.float32)
    for r in rows:
        depth[r, list(columns)] = distance
    return depth


def obs_for(depth, y=0.0, vx=0.0, yaw=0.0):
    kin = np.zeros(16, np.float32)
    kin[0], kin[1], kin[9] = y, vx, yaw
    return {"depth": depth, "kinematics": kin}


def synthetic_collision_shards(folder, episodes=40, seed=0):
    """Episodes whose last steps show a "car" (feature 0 high) before a collision; others never do."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    parts = []
    for e in range(episodes):
        n = int(rng.integers(20, 40))
        features = rng.normal(0, 0.1, (n, 160)).astype(np.float32)
        collided = np.zeros(n, bool)
        if e % 2 == 0:
            collided[-1] = True
            features[-10:, 0] += 1.5
        parts.append({"features": features, "actions": np.ones(n, np.int8), "collided": collided,
                      "episode": np.full(n, 100 + e, np.int64), "step": np.arange(n, dtype=np.int32),
                      "outcome": np.array(["collision" if e % 2 == 0 else "completed"])})
    for i in range(0, episodes, 10):
        chunk = parts[i:i + 10]
        np.savez(folder / f"shard_{i // 10:05d}.npz", **{k: np.concatenate([c[k] for c in chunk]) for k in chunk[0]})


def retrain_in_place(path):
    """Other weights at the same path (and a re-export of the same ones: not a retraining)."""
    from monoavoid.weights_io import file_digest, load_tensors, save_tensors

    tensors, sidecar = load_tensors(path, "test")
    before = file_digest(path)
    save_tensors(path, tensors, {**sidecar, "exported_again": True})
    assert file_digest(path) == before  # the same network, written again with another sidecar
    save_tensors(path, {k: v + 1 if v.is_floating_point() else v for k, v in tensors.items()}, sidecar)
    assert file_digest(path) != before


class StepsContingency:
    """A stand-in contingency for hybrid tests: flies `act_fn(obs)` (default: straight on, slowly) for `steps`
    steps after each `start`, then says it has finished."""

    finished = False

    def __init__(self, steps: int = 2, act_fn=None) -> None:
        self.length, self.act_fn = steps, act_fn

    def start(self, obs):
        self.steps, self.finished = 0, False

    def act(self, obs):
        self.steps += 1
        self.finished = self.steps == self.length
        return self.act_fn(obs) if self.act_fn else np.zeros(3, np.float32)
