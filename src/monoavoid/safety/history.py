"""Earlier frames for the collision predictor: the 160-vector of `offsets` steps ago, beside the current one.

The paper's predictor reads one frame (Table 4). A single frame cannot show a parked car the drone is passing,
once the car has left the camera's view, and such side collisions are most of the frames it misses
(docs/safety.md). `history=(10, 20)` appends the vectors of 10 and 20 steps ago (1 s and 2 s):
160 * 3 inputs, the rest of Table 4 unchanged. Before an episode has that many steps, its first frame stands in.
The empty history is the paper's network.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np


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
