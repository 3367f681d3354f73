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


DEFAULTS = " (defaults)"
"""A pin named "SYSTEM (defaults)" flies the system as shipped today; a pin named "SYSTEM" flies it on the
paper-course networks and the improved expert (`PAPER_COURSE`), the defaults when those pins were recorded, so
they hold on every CPU kind they were recorded on."""
PAPER_COURSE = {"rl": {"policy_weights": "policy"}, "hybrid-astar": {"policy_weights": "policy"},
                "hybrid-expert": {"policy_weights": "policy", "expert": "improved", "shield": "off"},
                "expert-only": {"expert": "improved", "depth_weights": "depth"}}
"""The settings the defaults moved from on 2026-12-18 (expert-only's depth CNN and hybrid-expert's shield on
2026-12-22), per system whose defaults moved."""


SHIELD_PIN = "hybrid-expert (defaults) on dense"
"""hybrid-expert as shipped on a course where its shield acts (the paper-street pin never alarms): `dense`, course
seed SHIELD_PIN_SEED, one of the suite's, where it completes with 3 shield steps and 3 hand-overs (the
suite's flights, results/suite_he/); pinned with its shield steps."""
SHIELD_PIN_SEED = 30_000_025


def _fly(name: str, seed: int) -> dict:
    import torch

    import monoavoid as m

    course = "paper"
    if name == SHIELD_PIN:
        name, course, seed = "hybrid-expert" + DEFAULTS, "dense", SHIELD_PIN_SEED
    system = name.removesuffix(DEFAULTS)
    options = {} if name.endswith(DEFAULTS) else PAPER_COURSE.get(system, {})
    threads = torch.get_num_threads()
    if _precision() != "bf16":
        torch.set_num_threads(1)  # as the fp32 pins were recorded
    env, pilot = m.make_system(system, depth="estimated", course=course, **options)
    try:
        row = m.rollout(env, pilot, seed=seed)
    finally:
        env.close()
        torch.set_num_threads(threads)
    keys = ("outcome", "steps", "nominal_steps", "contingency_steps", "activations", "final_x_m")
    return {k: row[k] for k in keys + (("shield_steps",) if course != "paper" else ())}


def _precision() -> str:
    """"bf16" where the CPU has it natively (pins recorded with torch's default threads), else "fp32-" + the CPU
    capability torch dispatches to (e.g. "fp32-AVX2"; pins recorded and flown with one thread): fp32 kernels of
    another instruction set may round differently, and an episode can turn on one rounding."""
    from monoavoid.perception.estimator import depth_precision

    return depth_precision()


def _pins() -> dict:
    """{"seed", "what", "by_precision": {"bf16"|"fp32-AVX2"|...: {system: episode}}}; files from before the fp32 pins held
    one precision's episodes at the top level."""
    pins = json.loads(EPISODES.read_text())
    if "episodes" in pins:
        pins["by_precision"] = {pins.pop("depth_precision"): pins.pop("episodes")}
    return pins


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted({name for episodes in _pins()["by_precision"].values() for name in episodes}))
def test_fixed_seed_episode_of_each_system_is_unchanged(name):
    """Pinned for each depth-CNN precision (`_precision`: bf16 and fp32 differ by ~1e-2 of a normalised unit,
    enough to change an episode's step count). Re-record on a CPU of each kind: `python tests/test_regression.py`."""
    pins = _pins()
    recorded = pins["by_precision"].get(_precision(), {})
    if name not in recorded:
        pytest.skip(f"{name!r} is not pinned with {_precision()} depth inference (pinned: "
                    f"{sorted(k for k, v in pins['by_precision'].items() if name in v)}); record it on such a CPU")
    assert _fly(name, pins["seed"]) == recorded[name]


def test_the_paper_course_pins_fly_what_the_defaults_were():
    """The pins without DEFAULTS fly the paper-course system: the policy, its CNN and predictor, the improved
    expert (what every system flew by default before 2026-12-18)."""
    from monoavoid.system.systems import SystemConfig, depth_weights_for, predictor_for

    for system, options in PAPER_COURSE.items():
        config = SystemConfig(system=system, **options)
        assert depth_weights_for(config) == "depth"
        assert config.expert == "improved" or system in ("rl", "hybrid-astar")
        if system != "rl":
            assert predictor_for(config) == ("collision_rl" if config.nominal == "rl" else "collision_straight")
            assert config.shield == "off"  # the paper's switch: every alarm hands over


if __name__ == "__main__":
    import monoavoid as m

    pins = _pins()
    seed = pins["seed"]
    names = [*m.SYSTEMS, *(system + DEFAULTS for system in PAPER_COURSE), SHIELD_PIN]
    pins["by_precision"][_precision()] = {name: _fly(name, seed) for name in names}
    EPISODES.write_text(json.dumps(pins, indent=2) + "\n")
    print(json.dumps(pins["by_precision"][_precision()], indent=2), file=sys.stderr)
