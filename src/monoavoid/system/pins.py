"""Regression pins: each registered network's output on one fixed, seeded input, recorded in its sidecar.

The input goes through everything a network's user goes through (raw metres and odometry -> `feature_vector`,
frame history, paper-action lookup; camera images -> the depth CNN's normalisation), so a change to feature
scaling, the history or the action mapping that would silently change what every shipped model does fails
`tests/test_regression.py`. After a deliberate change (a retrained network), re-record with
`python -m monoavoid.system.pins NAME ...` and say so in the commit.
"""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np

from monoavoid.registry import list_weights, weights_kind, weights_path
from monoavoid.sim.actions import PaperAction, paper_velocity_action
from monoavoid.weights_io import atomic_write_text

PIN_SEED = 20_261_216
PIN_STEPS = 25  # observations per pin: longer than the longest predictor history (20 steps)
ATOL = 1e-4  # fp32 CPU kernels agree to ~1e-6 across runs; a feature-scaling change moves outputs by >> 1e-2


def pin_observations(frames_in: int = 1) -> list[dict[str, np.ndarray]]:
    """PIN_STEPS seeded observations: image (144, 256, 3 * frames_in) uint8, depth and depth_estimate (9, 16)
    metres in (0.3, 30), kinematics (16,) around flight magnitudes, and a fixed track half width of 4 m
    (for policies with track-edge inputs; not drawn, so the other pins stay as recorded)."""
    rng = np.random.default_rng(PIN_SEED)
    observations: list[dict[str, np.ndarray]] = []
    for _ in range(PIN_STEPS):
        depth = rng.uniform(0.3, 30.0, (9, 16)).astype(np.float32)
        observations.append({
            "image": rng.integers(0, 256, (144, 256, 3 * frames_in), dtype=np.uint8),
            "depth": depth, "depth_estimate": depth,
            "kinematics": (rng.normal(0.0, 1.0, 16) * 2).astype(np.float32),
            "track_half_width": np.array([4.0], np.float32),
        })
    return observations


def pinned_output(name: str) -> list[float]:
    """The network's output on the pin input, flattened: depth metres (first 2 images), a policy's expected
    returns per paper action, or a predictor's P(collision) along the pin episode."""
    kind = weights_kind(name)
    if kind == "depth cnn":
        from monoavoid.perception.estimator import DepthEstimator

        estimator = DepthEstimator(name, precision="fp32", threads=1)
        images = np.stack([obs["image"] for obs in pin_observations(estimator.frames_in)[:2]])
        return [float(v) for v in estimator(images).ravel()]
    if kind == "rainbow policy":
        from monoavoid.policy.pilot import RLPilot

        pilot = RLPilot(name)
        return [float(v) for obs in pin_observations()[:4] for v in pilot.expected_returns(obs)]
    if kind == "collision predictor":
        from monoavoid.safety.predictor import LearnedPredictor

        predictor = LearnedPredictor(name)
        predictor.reset()
        actions = [paper_velocity_action(a) for a in PaperAction]
        return [predictor.probability(obs, actions[t % len(actions)]) for t, obs in enumerate(pin_observations())]
    raise ValueError(f"no pin input for weights {name!r} of kind {kind!r}")


def record_pin(name: str) -> dict[str, Any]:
    """Write the pin into `name`'s sidecar (atomically) and return it."""
    import torch

    torch.set_num_threads(1)
    pin = {"seed": PIN_SEED, "steps": PIN_STEPS, "atol": ATOL,
           "output": [round(v, 7) for v in pinned_output(name)],
           "what": "network output on monoavoid.system.pins.pin_observations(); checked by tests/test_regression.py"}
    sidecar_path = weights_path(name).with_suffix(".json")
    sidecar = json.loads(sidecar_path.read_text()) if sidecar_path.exists() else {}
    sidecar["regression_pin"] = pin
    atomic_write_text(sidecar_path, json.dumps(sidecar, indent=2))
    return pin


if __name__ == "__main__":
    # Re-pinning is what a retrain needs and nothing else: a bare call re-pinning every network would quietly
    # make tests/test_regression.py pass whatever changed.
    names = list_weights() if sys.argv[1:] == ["--all"] else sys.argv[1:]
    if not names:
        sys.exit("usage: python -m monoavoid.system.pins NAME [NAME ...] (the networks you retrained), or --all")
    for weights in names:
        print(weights, len(record_pin(weights)["output"]), "values pinned")
