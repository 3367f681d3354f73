"""Build the systems `monoavoid evaluate --system` flies: a pilot (maybe hybrid) and the env it flies.

Every system is a pilot over the velocity env. `--depth estimated` wraps the env with the depth CNN and points
every depth reader (contingency, trigger) at `depth_estimate`; `--depth true` reads the true map.
"""

from __future__ import annotations

from dataclasses import dataclass

from monoavoid.contingency.astar import AStarPlanner
from monoavoid.contingency.expert import make_expert
from monoavoid.contingency.trigger import CorridorTrigger
from monoavoid.sim.config import EnvConfig
from monoavoid.sim.env import StreetCourseEnv
from monoavoid.sim.pilots import DepthDodgePilot, Pilot, StraightPilot
from monoavoid.system.hybrid import HybridPilot

SYSTEMS = ("straight", "dodge", "expert-only", "astar-only", "rl", "hybrid-expert", "hybrid-astar")
NOT_YET = {
    "hybrid-expert": "the Rainbow policy and the collision predictor",
    "hybrid-astar": "the Rainbow policy and the collision predictor",
}


@dataclass(frozen=True)
class SystemConfig:
    system: str = "expert-only"
    depth: str = "true"
    """"true" (the env's depth) or "estimated" (the depth CNN's)."""
    expert: str = "improved"
    """"paper" (Algorithm 1) or "improved" (corridor-clearing)."""
    trigger_range_m: float = 8.0
    """Stand-in trigger: obstacle in the corridor nearer than this starts the contingency."""
    threshold: float = 0.5
    depth_weights: str | None = None
    policy_weights: str | None = None
    """Rainbow weights for `rl` (default: the shipped policy for the depth mode)."""

    def __post_init__(self) -> None:
        if self.system not in SYSTEMS:
            raise ValueError(f"unknown system {self.system!r}; choose one of {', '.join(SYSTEMS)}")
        if self.depth not in ("true", "estimated"):
            raise ValueError(f"depth must be 'true' or 'estimated', got {self.depth!r}")
        if self.expert not in ("paper", "improved"):
            raise ValueError(f"expert must be 'paper' or 'improved', got {self.expert!r}")
        if self.system in NOT_YET:
            raise ValueError(f"system {self.system!r} needs {NOT_YET[self.system]}, which is not built yet; "
                             f"available now: straight, dodge, expert-only, astar-only, rl")


def build_env(config: SystemConfig, env_config: EnvConfig | None = None):
    env = StreetCourseEnv(env_config)
    if config.depth == "estimated":
        from monoavoid.perception.estimator import DepthEstimator
        from monoavoid.sim.wrappers import DepthEstimate

        return DepthEstimate(env, DepthEstimator(config.depth_weights, threads=1))
    return env


def build_pilot(config: SystemConfig, env_config: EnvConfig | None = None) -> Pilot:
    env_config = env_config or EnvConfig()
    key = "depth_estimate" if config.depth == "estimated" else "depth"
    if config.system == "straight":
        return StraightPilot()
    if config.system == "rl":
        from monoavoid.policy.pilot import RLPilot, shipped_policy_weights

        weights = config.policy_weights or shipped_policy_weights("policy_true_l20" if config.depth == "true" else "policy")
        return RLPilot(weights, depth_key=key)
    if config.system == "dodge":
        return DepthDodgePilot(env_config, depth_key=key)
    trigger = CorridorTrigger(env_config, depth_key=key, range_m=config.trigger_range_m)
    if config.system == "expert-only":
        return HybridPilot(StraightPilot(), trigger, make_expert(config.expert, env_config, key), config.threshold)
    if config.system == "astar-only":
        return HybridPilot(StraightPilot(), trigger, AStarPlanner(env_config, key), config.threshold)
    raise ValueError(f"system {config.system!r} is not buildable")
