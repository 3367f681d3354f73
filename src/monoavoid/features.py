"""What the networks read. The paper's 160-vector: normalised depth (144) + normalised kinematics (16), read by
the paper-course policies and collision predictors. Policies and predictors trained on the course family (issues
18, 19) may also read the track's edges (`POLICY_INPUTS["track"]`): on a street of another width p_y alone cannot
say where they are. Networks that read earlier frames too stack them (`FrameHistory`, "Earlier frames" below)."""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np

from monoavoid.sim.env import KINEMATICS_BOUND

# Typical magnitudes of each kinematics entry in flight, so that normalised values are O(1):
# p_y (track half width), v (3 m/s), a, angles, rates, angular accelerations.
KINEMATICS_SCALE = np.array([5, 3, 3, 1, 5, 5, 5, 0.5, 0.5, 1.0, 2, 2, 2, 20, 20, 20], np.float32)
assert KINEMATICS_SCALE.shape == KINEMATICS_BOUND.shape
EDGE_SCALE_M = 5.0  # the paper's track half width, as for p_y

# Policy input sets -> vector length. "paper": the 160-vector; "track": + the distance to the left and right
# track edges (half width -/+ p_y, metres / EDGE_SCALE_M), from the observation's `track_half_width`.
POLICY_INPUTS = {"paper": 160, "track": 162}


def feature_vector(depth_m: np.ndarray, kinematics: np.ndarray, max_depth_m: float = 30.0) -> np.ndarray:
    """(..., 9, 16) metres and (..., 16) kinematics -> (..., 160) float32; depth in [-1, 1], kinematics clipped
    to [-5, 5]."""
    depth = np.clip(np.asarray(depth_m, np.float32), 0, max_depth_m) * (2 / max_depth_m) - 1
    kin = np.clip(np.asarray(kinematics, np.float32) / KINEMATICS_SCALE, -5, 5)
    return np.concatenate([depth.reshape(*depth.shape[:-2], -1), kin], axis=-1).astype(np.float32)


def edge_features(kinematics: np.ndarray, track_half_width_m: np.ndarray) -> np.ndarray:
    """(..., 16) kinematics and (..., 1) half width -> (..., 2) float32: the drone's distance to the left
    (+y) and the right (-y) track edge, / EDGE_SCALE_M, clipped to [-5, 5] (negative: beyond the edge)."""
    p_y = np.asarray(kinematics, np.float32)[..., :1]
    half = np.asarray(track_half_width_m, np.float32).reshape(p_y.shape)
    return np.clip(np.concatenate([half - p_y, half + p_y], axis=-1) / EDGE_SCALE_M, -5, 5).astype(np.float32)


def with_track_edges(vectors: np.ndarray, track_half_width_m: np.ndarray) -> np.ndarray:
    """(N, 160) paper vectors (as collected) and (N,) half widths -> (N, 162): the "track" set, its edges from the
    vector's own p_y (entry 144, normalised by KINEMATICS_SCALE[0]), as `policy_features` makes them in flight."""
    p_y = np.asarray(vectors, np.float32)[:, 144:145] * KINEMATICS_SCALE[0]
    kinematics = np.zeros((len(p_y), len(KINEMATICS_SCALE)), np.float32)
    kinematics[:, :1] = p_y
    edges = edge_features(kinematics, np.asarray(track_half_width_m, np.float32).reshape(-1, 1))
    return np.concatenate([np.asarray(vectors, np.float32), edges], axis=1)


def check_policy_inputs(inputs: str) -> int:
    """The vector length of a policy input set, or ValueError naming the known ones."""
    if inputs not in POLICY_INPUTS:
        raise ValueError(f"policy inputs must be one of {sorted(POLICY_INPUTS)}, got {inputs!r}")
    return POLICY_INPUTS[inputs]


def policy_features(depth_m: np.ndarray, obs: dict[str, np.ndarray], inputs: str = "paper") -> np.ndarray:
    """The vector a policy with input set `inputs` reads, from a depth map (the true or the estimated one)
    and the observation's kinematics (and, for "track", its `track_half_width`)."""
    check_policy_inputs(inputs)
    base = feature_vector(depth_m, obs["kinematics"])
    if inputs == "paper":
        return base
    return np.concatenate([base, edge_features(obs["kinematics"], obs["track_half_width"])], axis=-1)


# Earlier frames: the vector of `offsets` steps ago, beside the current one. The paper's networks read one frame
# (Table 4). A single frame cannot show a parked car the drone is passing, once the car has left the camera's
# view, and such side collisions are most of the frames the predictor misses (docs/safety.md): `history=(10, 20)`
# appends the vectors of 10 and 20 steps ago (1 s and 2 s), 160 * 3 inputs, the rest of Table 4 unchanged. Nor can
# one frame show how fast a crossing person moves: the Rainbow policy reads earlier frames the same way
# (`train-policy --history`, `RLPilot`). Before an episode has that many steps, its first frame stands in; the
# empty history is the paper's network.


def check_history(history: Sequence[int]) -> tuple[int, ...]:
    """Validated offsets as a sorted tuple; ValueError naming the bad entry."""
    offsets = tuple(int(o) for o in history)
    for offset, raw in zip(offsets, history, strict=True):
        if offset < 1 or offset != raw:
            raise ValueError(f"history offsets are whole numbers of steps >= 1 (e.g. 10,20), got {raw!r}")
    if len(set(offsets)) != len(offsets):
        raise ValueError(f"history offsets repeat: {list(history)}")
    return tuple(sorted(offsets))


def stacked_features(features: np.ndarray, step: np.ndarray, history: Sequence[int]) -> np.ndarray:
    """[N, F] frames of whole episodes in step order (step 0 first) -> [N, F * (1 + len(history))]:
    each frame, then the frame `offset` steps earlier in the same episode (its first frame when too early)."""
    if not history:
        return features
    index = np.arange(len(step))
    columns = [features] + [features[index - np.minimum(offset, step)] for offset in history]
    return np.concatenate(columns, axis=1)


class FrameHistory:
    """The same stacking, online: `push(frame)` once per step of an episode, `stacked()` for the newest frame."""

    def __init__(self, history: Sequence[int]) -> None:
        self.history = check_history(history)
        self._frames: deque[np.ndarray] = deque(maxlen=(max(self.history) if self.history else 0) + 1)
        self._first: np.ndarray | None = None

    def reset(self) -> None:
        self._frames.clear()
        self._first = None

    def push(self, frame: np.ndarray) -> None:
        if self._first is None:
            self._first = frame
        self._frames.append(frame)

    def stacked(self) -> np.ndarray:
        if not self._frames:
            raise RuntimeError("FrameHistory.stacked() before any push(); push the current frame first")
        newest = len(self._frames) - 1
        earlier = [self._frames[newest - offset] if offset <= newest else self._first for offset in self.history]
        return np.concatenate([self._frames[-1], *earlier])
