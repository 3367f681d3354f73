"""`rollout`: fly one episode with a pilot, the one episode loop every caller uses (evaluation, data collection,
the demo, the training's greedy evaluations, the tests).

A pilot is anything with `reset(seed)` and `act(obs) -> action`. A pilot that hands control to somebody else
(the hybrid) says who chose each action in its `controller` attribute ("nominal", "shield" or "contingency"); rollout
marks contingency steps on the env before stepping, so that they do not count towards the env's nominal-step
timeout (docs/DESIGN.md: the paper's expert-only episodes outlast its step limit). Callers never do that
bookkeeping themselves.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

NOMINAL, CONTINGENCY = "nominal", "contingency"


@runtime_checkable
class Pilot(Protocol):
    """What the env can be flown by: `reset(seed)` before each episode, then `act(obs)` every step."""

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, obs: dict[str, np.ndarray]) -> Any: ...


StepCallback = Callable[[dict[str, np.ndarray], Any, str], None]
"""`on_step(obs, action, controller)`: called each step after the pilot chose `action` for `obs`, before the env
steps (so `env.render()` there shows the state the pilot acted on)."""


def controller_of(pilot: Pilot) -> str:
    """Who chose the pilot's last action: its `controller` attribute, "nominal" for a pilot without one."""
    return str(getattr(pilot, "controller", NOMINAL))


def rollout(env: Any, pilot: Pilot, seed: int, *, record: bool = False, on_step: StepCallback | None = None,
            options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Reset `env` with course `seed` (and `options`), fly `pilot` until the episode ends, return its row.

    The row: seed, outcome ("completed", "collision", "out_of_bounds", "timeout"), steps (total 10 Hz steps),
    nominal_steps, contingency_steps, activations (hand-overs, for a hybrid pilot), handback_alarms, releases,
    shield_steps (steps a hybrid's shield flew instead of the pilot), last_controller (who flew the step the
    episode ended on: the one who crashed, for a collision), final_x_m, collision_with
    ("" unless a collision), collided_after_contingency (0/1), total_reward, wall_s. With `record`, also xy
    (steps + 1, 2) world metres, controllers (steps,) and cars (each obstacle's (4, 2) footprint: the cars,
    then the props at their start).
    """
    start = time.perf_counter()
    unwrapped = env.unwrapped
    obs, info = env.reset(seed=seed, options=options)
    pilot.reset(seed)
    xy = [(info["x_m"], info["y_m"])]
    controllers: list[str] = []
    controller = NOMINAL
    contingency_steps = 0
    total_reward = 0.0
    while True:
        action = pilot.act(obs)
        controller = controller_of(pilot)
        unwrapped.set_contingency_active(controller == CONTINGENCY)
        contingency_steps += controller == CONTINGENCY
        if on_step is not None:
            on_step(obs, action, controller)
        obs, reward, terminated, truncated, info = env.step(action)
        total_reward += float(reward)
        if record:
            xy.append((info["x_m"], info["y_m"]))
            controllers.append(controller)
        if terminated or truncated:
            break
    unwrapped.set_contingency_active(False)
    row: dict[str, Any] = {
        "seed": seed,
        "outcome": info["outcome"],
        "steps": info["steps"],
        "nominal_steps": info["nominal_steps"],
        "contingency_steps": contingency_steps,
        "activations": int(getattr(pilot, "activations", 0)),
        "handback_alarms": int(getattr(getattr(pilot, "log", None), "handback_alarms", 0)),
        "releases": int(getattr(getattr(pilot, "log", None), "releases", 0)),
        "shield_steps": int(getattr(getattr(pilot, "log", None), "shield_steps", 0)),
        "final_x_m": round(info["x_m"], 3),
        "collision_with": info.get("collision_with") or "",
        "collided_after_contingency": int(info["outcome"] == "collision" and contingency_steps > 0),
        "last_controller": controller,
        "total_reward": total_reward,
        "wall_s": round(time.perf_counter() - start, 3),
    }
    if record:
        row["xy"] = np.asarray(xy)
        row["controllers"] = controllers
        row["cars"] = unwrapped.layout.footprints()
        row["track_half_width_m"] = unwrapped.layout.track_half_width_m  # this episode's (a course may draw it)
    return row
