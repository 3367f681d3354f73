"""Wrappers over the velocity env: the paper's discrete actions, and the slot for estimated depth.

`PaperActions` turns any velocity env into the paper's Discrete(4) env with the same mapping the registered
`monoavoid/StreetCourse-v0` uses. `DepthEstimate` adds `depth_estimate` (9, 16, metres) from any estimator
callable that maps a batch of images (B, H, W, 3) uint8 to depth maps (B, 9, 16): the depth CNN
(perception) plugs in here; the sim package itself imports no torch.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import gymnasium as gym
import numpy as np

from monoavoid.sim.actions import PaperAction, paper_action_to_velocity, velocity_action

DepthEstimator = Callable[[np.ndarray], np.ndarray]


class PaperActions(gym.ActionWrapper):
    """Discrete(4) {LEFT, FORWARD, RIGHT, REVERSE} over a velocity-command env."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        if not isinstance(env.action_space, gym.spaces.Box) or env.action_space.shape != (3,):
            raise ValueError(f"PaperActions wraps a velocity env with a Box(3) action space, got {env.action_space}")
        self.action_space = gym.spaces.Discrete(len(PaperAction))

    def action(self, action: Any) -> np.ndarray:
        return velocity_action(*paper_action_to_velocity(action))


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

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        estimate = np.asarray(self.estimator(observation["image"][None]), np.float32)
        expected = (1, *_shape_of(self.observation_space, "depth_estimate"))
        if estimate.shape != expected:
            raise ValueError(f"depth estimator returned shape {estimate.shape}, expected {expected}")
        return {**observation, "depth_estimate": np.clip(estimate[0], 0.0, self.max_depth_m)}


class VectorDepthEstimate(gym.vector.VectorObservationWrapper):
    """`DepthEstimate` for a vector env: one estimator call on all envs' images per step (batched inference)."""

    def __init__(self, env: gym.vector.VectorEnv, estimator: DepthEstimator, max_depth_m: float = 30.0) -> None:
        super().__init__(env)
        single = env.single_observation_space
        if not isinstance(single, gym.spaces.Dict) or "image" not in single.spaces or "depth" not in single.spaces:
            raise ValueError("VectorDepthEstimate wraps street-course envs whose observation has 'image' and 'depth'")
        self.estimator = estimator
        self.max_depth_m = float(max_depth_m)
        depth_space = single.spaces["depth"]
        self.single_observation_space = gym.spaces.Dict(
            {**single.spaces, "depth_estimate": gym.spaces.Box(0.0, self.max_depth_m, depth_space.shape, np.float32)}
        )
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, env.num_envs)

    def observations(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        estimate = np.asarray(self.estimator(observations["image"]), np.float32)
        expected = (self.num_envs, *_shape_of(self.single_observation_space, "depth_estimate"))
        if estimate.shape != expected:
            raise ValueError(f"depth estimator returned shape {estimate.shape}, expected {expected}")
        return {**observations, "depth_estimate": np.clip(estimate, 0.0, self.max_depth_m)}
