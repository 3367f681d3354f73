"""Regression pins: every registered network's output on a fixed input (recorded in its sidecar), and one
fixed-seed episode per system, flown end to end (camera -> depth CNN -> pilot, predictor, contingency).

A failure here means the shipped models now do something else: a change to feature scaling, the frame history,
the action mapping, the controller or the scene. If the change is deliberate, re-record (the command is in each
docstring) and re-make what depends on it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from monoavoid.registry import list_weights, load_weights

EPISODES = Path(__file__).with_name("regression_episodes.json")


@pytest.mark.parametrize("name", list_weights())
def test_network_output_on_the_pin_input_is_unchanged(name):
    """Re-record: `python -m monoavoid.system.pins NAME`."""
    from monoavoid.system.pins import pinned_output

    pin = load_weights(name).sidecar.get("regression_pin")
    assert pin is not None, f"{name}'s sidecar has no regression_pin; record it with `python -m monoavoid.system.pins {name}`"
    np.testing.assert_allclose(pinned_output(name), pin["output"], atol=pin["atol"], rtol=0)


def test_the_pin_catches_a_change_of_feature_scaling(monkeypatch):
    """The pin has teeth: 10 % on the p_y scale moves the policy's expected returns past the tolerance."""
    from monoavoid import features
    from monoavoid.system.pins import pinned_output

    pin = load_weights("policy").sidecar["regression_pin"]
    scale = features.KINEMATICS_SCALE.copy()
    scale[0] *= 1.1
    monkeypatch.setattr(features, "KINEMATICS_SCALE", scale)
    assert np.abs(np.array(pinned_output("policy")) - pin["output"]).max() > 10 * pin["atol"]


def _fly(system: str, seed: int) -> dict:
    import monoavoid as m

    env, pilot = m.make_system(system, depth="estimated")
    try:
        row = m.rollout(env, pilot, seed=seed)
    finally:
        env.close()
    return {k: row[k] for k in ("outcome", "steps", "nominal_steps", "contingency_steps", "activations", "final_x_m")}


def _precision() -> str:
    from monoavoid.perception.estimator import bf16_supported

    return "bf16" if bf16_supported() else "fp32"


@pytest.mark.slow
@pytest.mark.parametrize("system", sorted(json.loads(EPISODES.read_text())["episodes"]))
def test_fixed_seed_episode_of_each_system_is_unchanged(system):
    """Re-record: `python tests/test_regression.py`."""
    pins = json.loads(EPISODES.read_text())
    if pins["depth_precision"] != _precision():
        pytest.skip(f"pinned with {pins['depth_precision']} depth inference; this CPU runs {_precision()}")
    assert _fly(system, pins["seed"]) == pins["episodes"][system]


if __name__ == "__main__":
    import monoavoid as m

    seed = 3
    episodes = {system: _fly(system, seed) for system in m.SYSTEMS}
    EPISODES.write_text(json.dumps({"what": json.loads(EPISODES.read_text())["what"], "seed": seed,
                                    "depth_precision": _precision(), "episodes": episodes}, indent=2) + "\n")
    print(json.dumps(episodes, indent=2), file=sys.stderr)
