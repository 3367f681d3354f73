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
from monoavoid.sim.wrappers import depth_key
from monoavoid.system.hybrid import HybridPilot

SYSTEMS = ("straight", "dodge", "expert-only", "astar-only", "rl", "hybrid-expert", "hybrid-astar")
TRIGGERS = ("learned", "corridor")


@dataclass(frozen=True)
class SystemConfig:
    system: str = "expert-only"
    depth: str = "true"
    """"true" (the env's depth) or "estimated" (the depth CNN's)."""
    expert: str = "improved"
    """"paper" (Algorithm 1) or "improved" (corridor-clearing)."""
    trigger: str = "learned"
    """"learned": the collision predictor (trained on the nominal pilot's flights: RL or straight line);
    "corridor": the geometric stand-in (obstacle in the drone's corridor nearer than `trigger_range_m`)."""
    trigger_range_m: float = 8.0
    threshold: float = 0.5
    depth_weights: str | None = None
    policy_weights: str | None = None
    """Rainbow weights for `rl` and the hybrids (default: the shipped policy for the depth mode)."""
    forward_margin: float | None = None
    """RL pilot: fly FORWARD unless another action's expected return is larger by more than this (None: the
    policy sidecar's value, 0 if it has none; 0 = plain argmax)."""
    collision_weights: str | None = None
    """Collision predictor weights (default: the shipped one for the nominal pilot)."""
    fresh_history_at_handback: bool = False
    """A predictor with earlier frames forgets them at each hand-back (HybridPilot says why)."""

    def __post_init__(self) -> None:
        if self.system not in SYSTEMS:
            raise ValueError(f"unknown system {self.system!r}; choose one of {', '.join(SYSTEMS)}")
        if self.depth not in ("true", "estimated"):
            raise ValueError(f"depth must be 'true' or 'estimated', got {self.depth!r}")
        if self.expert not in ("paper", "improved"):
            raise ValueError(f"expert must be 'paper' or 'improved', got {self.expert!r}")
        if self.trigger not in TRIGGERS:
            raise ValueError(f"trigger must be one of {', '.join(TRIGGERS)}, got {self.trigger!r}")


def build_env(config: SystemConfig, env_config: EnvConfig | None = None):
    env = StreetCourseEnv(env_config)
    if config.depth == "estimated":
        from monoavoid.perception.estimator import with_estimated_depth

        return with_estimated_depth(env, config.depth_weights)
    return env


def _rl_pilot(config: SystemConfig, key: str) -> Pilot:
    from monoavoid.policy.pilot import RLPilot, default_policy_weights

    return RLPilot(config.policy_weights or default_policy_weights(config.depth), depth_key=key,
                   forward_margin=config.forward_margin)


def _trigger(config: SystemConfig, env_config: EnvConfig, key: str, nominal: str):
    if config.trigger == "corridor":
        return CorridorTrigger(env_config, depth_key=key, range_m=config.trigger_range_m)
    from monoavoid.safety.predictor import LearnedPredictor, shipped_collision_weights

    return LearnedPredictor(config.collision_weights or shipped_collision_weights(nominal), depth_key=key)


def build_pilot(config: SystemConfig, env_config: EnvConfig | None = None) -> Pilot:
    env_config = env_config or EnvConfig()
    key = depth_key(config.depth)
    if config.system == "straight":
        return StraightPilot()
    if config.system == "rl":
        return _rl_pilot(config, key)
    if config.system == "dodge":
        return DepthDodgePilot(env_config, depth_key=key)
    expert = make_expert(config.expert, env_config, key)
    if config.system == "expert-only":
        return HybridPilot(StraightPilot(), _trigger(config, env_config, key, "straight"), expert, config.threshold)
    if config.system == "astar-only":
        return HybridPilot(StraightPilot(), _trigger(config, env_config, key, "straight"), AStarPlanner(env_config, key),
                           config.threshold)
    if config.system == "hybrid-expert":
        return HybridPilot(_rl_pilot(config, key), _trigger(config, env_config, key, "rl"), expert, config.threshold,
                           fresh_history_at_handback=config.fresh_history_at_handback)
    if config.system == "hybrid-astar":
        return HybridPilot(_rl_pilot(config, key), _trigger(config, env_config, key, "rl"), AStarPlanner(env_config, key),
                           config.threshold, fresh_history_at_handback=config.fresh_history_at_handback)
    raise ValueError(f"system {config.system!r} is not buildable")
