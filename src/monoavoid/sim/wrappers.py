"""Wrappers over the velocity env: the paper's discrete actions, and the slot for estimated depth.

`PaperActions` turns any velocity env into the paper's Discrete(4) env with the same mapping the registered
`monoavoid/StreetCourse-v0` uses. `DepthEstimate` adds `depth_estimate` (9, 16, metres) from any estimator
callable that maps a batch of images (B, H, W, 3) uint8 to depth maps (B, 9, 16): the depth CNN
(perception) plugs in here; the sim package itself imports no torch.

Fail safe: a non-finite estimate cell (NaN, +-inf) becomes 0.0 m, an obstacle at the drone, never free space;
the wrappers count them (`nonfinite_cells`) and log a warning (once per episode for `DepthEstimate`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, cast

import gymnasium as gym
import numpy as np

from monoavoid.sim.actions import PaperAction, paper_velocity_action

DepthEstimator = Callable[[np.ndarray], np.ndarray]

log = logging.getLogger(__name__)


def _safe_estimate(estimate: np.ndarray, max_depth_m: float) -> tuple[np.ndarray, int]:
    """The estimate clipped to [0, max_depth_m] with non-finite cells set to 0.0, and how many there were."""
    bad = ~np.isfinite(estimate)
    clipped = np.clip(estimate, 0.0, max_depth_m)
    count = int(np.count_nonzero(bad))
    if count:
        clipped[bad] = 0.0
    return clipped, count


class PaperActions(gym.ActionWrapper):
    """Discrete(4) {LEFT, FORWARD, RIGHT, REVERSE} over a velocity-command env."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        if not isinstance(env.action_space, gym.spaces.Box) or env.action_space.shape != (3,):
            raise ValueError(f"PaperActions wraps a velocity env with a Box(3) action space, got {env.action_space}")
        self.action_space = gym.spaces.Discrete(len(PaperAction))

    def action(self, action: Any) -> np.ndarray:
        return paper_velocity_action(action)


def depth_key(depth: str) -> str:
    """The observation key a pilot reads for `depth` mode "true" or "estimated" (the DepthEstimate wrapper's)."""
    return "depth_estimate" if depth == "estimated" else "depth"


def _shape_of(space: gym.Space, key: str) -> tuple[int, ...]:
    """The shape of the Box `space[key]` of a Dict space."""
    box = cast(gym.spaces.Dict, space).spaces[key]
    assert box.shape is not None  # a Box's
    return box.shape


class DepthEstimate(gym.ObservationWrapper):
    """Adds `depth_estimate` float32 (rows, cols) in metres, from `estimator(images[None])[0]`."""

    def __init__(self, env: gym.Env, estimator: DepthEstimator, max_depth_m: float | None = None) -> None:
        super().__init__(env)
        base = env.observation_space
        if not isinstance(base, gym.spaces.Dict) or "depth" not in base.spaces or "image" not in base.spaces:
            raise ValueError("DepthEstimate wraps a street-course env whose observation has 'image' and 'depth'")
        depth_space = base.spaces["depth"]
        if max_depth_m is None:
            if not isinstance(depth_space, gym.spaces.Box):
                raise ValueError("DepthEstimate reads the depth range from the env's 'depth' Box space; this env's "
                                 f"is {depth_space}: pass max_depth_m")
            self.max_depth_m = float(depth_space.high.max())
        else:
            self.max_depth_m = float(max_depth_m)
        self.estimator = estimator
        self.observation_space = gym.spaces.Dict(
            {**base.spaces, "depth_estimate": gym.spaces.Box(0.0, self.max_depth_m, depth_space.shape, np.float32)}
        )
        self.nonfinite_cells = 0
        """Non-finite estimate cells this episode (each read as 0.0 m)."""
        self.total_nonfinite_cells = 0
        """... since the wrapper was made."""
        self._warned = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self.nonfinite_cells = 0
        self._warned = False
        return super().reset(seed=seed, options=options)

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        estimate = np.asarray(self.estimator(observation["image"][None]), np.float32)
        expected = (1, *_shape_of(self.observation_space, "depth_estimate"))
        if estimate.shape != expected:
            raise ValueError(f"depth estimator returned shape {estimate.shape}, expected {expected}")
        depth, bad = _safe_estimate(estimate[0], self.max_depth_m)
        if bad:
            self.nonfinite_cells += bad
            self.total_nonfinite_cells += bad
            if not self._warned:
                self._warned = True
                log.warning("depth estimator returned %d non-finite cells; read as obstacles at 0 m (further ones "
                            "this episode are counted in nonfinite_cells)", bad)
        return {**observation, "depth_estimate": depth}


class VectorDepthEstimate(gym.vector.VectorObservationWrapper):
    """`DepthEstimate` for a vector env: one estimator call on all envs' images per step (batched inference)."""

    def __init__(self, env: gym.vector.VectorEnv, estimator: DepthEstimator, max_depth_m: float | None = None) -> None:
        super().__init__(env)
        single = env.single_observation_space
        if not isinstance(single, gym.spaces.Dict) or "image" not in single.spaces or "depth" not in single.spaces:
            raise ValueError("VectorDepthEstimate wraps street-course envs whose observation has 'image' and 'depth'")
        self.estimator = estimator
        depth_space = single.spaces["depth"]
        # the camera's range, as `DepthEstimate` reads it, unless told: a course with another range clips alike
        assert isinstance(depth_space, gym.spaces.Box)
        self.max_depth_m = float(np.max(depth_space.high)) if max_depth_m is None else float(max_depth_m)
        self.single_observation_space = gym.spaces.Dict(
            {**single.spaces, "depth_estimate": gym.spaces.Box(0.0, self.max_depth_m, depth_space.shape, np.float32)}
        )
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, env.num_envs)
        self.nonfinite_cells = 0
        """Non-finite estimate cells since the wrapper was made, over all envs (each read as 0.0 m)."""

    def observations(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        estimate = np.asarray(self.estimator(observations["image"]), np.float32)
        expected = (self.num_envs, *_shape_of(self.single_observation_space, "depth_estimate"))
        if estimate.shape != expected:
            raise ValueError(f"depth estimator returned shape {estimate.shape}, expected {expected}")
        depth, bad = _safe_estimate(estimate, self.max_depth_m)
        if bad:
            if not self.nonfinite_cells:  # once per wrapper: its envs reset on their own
                log.warning("depth estimator returned %d non-finite cells; read as obstacles at 0 m (further ones "
                            "are counted in nonfinite_cells)", bad)
            self.nonfinite_cells += bad
        return {**observations, "depth_estimate": depth}
