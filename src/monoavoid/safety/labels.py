"""Training labels of the collision predictor: step t is positive when a collision happens within the next
`horizon` steps (the paper's 10 steps = 1 s at 10 Hz)."""

from __future__ import annotations

import numpy as np

HORIZON_STEPS = 10


def collision_labels(collided: np.ndarray, horizon: int = HORIZON_STEPS) -> np.ndarray:
    """Labels (bool, same length) of one episode from its per-step collision flags.

    `collided[t]` is True when the env step taken with action t ended in a collision, i.e. frame t + 1 shows
    it. Step t is labelled positive when any of frames t + 1 .. t + horizon shows a collision, i.e. when any of
    `collided[t : t + horizon]` is True. An episode shorter than `horizon` that ends in a collision is positive
    throughout."""
    flags = np.asarray(collided, bool)
    if flags.ndim != 1:
        raise ValueError(f"collided must be one episode's 1-D flags, got shape {flags.shape}")
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    # Reverse cumulative window: positive if a flag lies at index t..t+horizon-1.
    padded = np.concatenate([flags, np.zeros(horizon, bool)]).astype(np.int32)
    window = np.convolve(padded, np.ones(horizon, np.int32))[horizon - 1: horizon - 1 + len(flags)]
    return window > 0


def episode_labels(collided: np.ndarray, episode: np.ndarray, horizon: int = HORIZON_STEPS) -> np.ndarray:
    """Labels of many episodes stored back to back (`episode` is each step's episode id, in contiguous runs)."""
    collided = np.asarray(collided, bool)
    episode = np.asarray(episode)
    labels = np.zeros(len(collided), bool)
    if len(episode) == 0:
        return labels
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    ends = np.r_[starts[1:], len(episode)]
    for start, end in zip(starts, ends, strict=True):
        labels[start:end] = collision_labels(collided[start:end], horizon)
    return labels
