"""Fly one episode with a pilot and keep what a plot, a video or a table needs."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from monoavoid.sim.actions import action_to_velocity, paper_action_to_velocity
from monoavoid.sim.env import StreetCourseEnv
from monoavoid.system.pilots import Pilot


@dataclass
class EpisodeRecord:
    """The trajectory and outcome of one episode."""

    seed: int
    outcome: str
    steps: int
    total_reward: float
    xy_m: np.ndarray  # (steps + 1, 2) world x, y
    commands: np.ndarray  # (steps, 3) body-frame forward m/s, lateral m/s, yaw rate rad/s
    car_footprints: list[np.ndarray]  # each (4, 2)
    frames: list[np.ndarray] = field(default_factory=list)
    collision_with: str | None = None

    def summary(self) -> dict:
        return {
            "seed": self.seed,
            "outcome": self.outcome,
            "steps": self.steps,
            "final_x_m": float(self.xy_m[-1, 0]),
            "total_reward": self.total_reward,
            "collision_with": self.collision_with,
        }


def run_episode(
    env: StreetCourseEnv,
    pilot: Pilot,
    seed: int,
    record_frames: bool = False,
    on_step: Callable[[dict, np.ndarray, dict], None] | None = None,
) -> EpisodeRecord:
    """Reset `env` with `seed`, fly `pilot` until the episode ends; frames need render_mode="rgb_array"."""
    obs, info = env.reset(seed=seed)
    pilot.reset(seed)
    xy = [(info["x_m"], info["y_m"])]
    commands = []
    frames = []
    total = 0.0
    if record_frames:
        frames.append(env.render())
    while True:
        command = pilot.act(obs)
        obs, reward, terminated, truncated, info = env.step(command)
        total += reward
        xy.append((info["x_m"], info["y_m"]))
        commands.append(action_to_velocity(command) if np.ndim(command) else paper_action_to_velocity(command))
        if record_frames:
            frames.append(env.render())
        if on_step is not None:
            on_step(obs, command, info)
        if terminated or truncated:
            break
    assert env.layout is not None
    return EpisodeRecord(
        seed=seed,
        outcome=info["outcome"],
        steps=info["steps"],
        total_reward=total,
        xy_m=np.asarray(xy),
        commands=np.asarray(commands),
        car_footprints=[car.footprint() for car in env.layout.cars],
        frames=frames,
        collision_with=info.get("collision_with"),
    )
