"""Mirror augmentation of the collision predictor's data: a frame of the mirror-image course is the mirrored frame."""

import numpy as np
import torch

from monoavoid.policy.features import feature_vector, mirror_features
from monoavoid.safety.training import _BatchMirror
from monoavoid.sim.actions import MIRRORED_PAPER_ACTION, PaperAction, paper_action_to_velocity, velocity_action
from monoavoid.sim.env import StreetCourseEnv

LATERAL = np.array([2.0, -1.5, 2.0, -0.4, 1.1, -2.2])
YAW = np.array([5.0, -8.0, 3.0, 0.0, -6.0, 9.0])


def _fly(env: StreetCourseEnv, side: float) -> list[np.ndarray]:
    obs, _ = env.reset(seed=3, options={"car_lateral_m": (side * LATERAL).tolist(), "car_yaw_deg": (side * YAW).tolist()})
    frames = [feature_vector(obs["depth"], obs["kinematics"])]
    for t in range(25):  # a weave with a yaw command, so every mirrored kinematics entry is exercised
        obs, *_ = env.step(velocity_action(3.0, side * 1.2 * np.sin(t / 4), side * 0.3 * np.cos(t / 5)))
        frames.append(feature_vector(obs["depth"], obs["kinematics"]))
    return frames


def test_a_frame_of_the_mirrored_course_is_the_mirrored_frame():
    env = StreetCourseEnv(car_x_m=(9.0, 35.0, 50.0, 65.0, 80.0, 95.0))  # first car in view, off-centre
    try:
        original, mirrored = _fly(env, 1.0), _fly(env, -1.0)
    finally:
        env.close()
    for a, b in zip(original, mirrored):
        kin_a, kin_b = mirror_features(a)[144:], b[144:]
        assert np.allclose(kin_a, kin_b, atol=0.02), np.abs(kin_a - kin_b).max()
        # Depth is normalised to [-1, 1] over 30 m: 0.05 is 0.75 m. The houses and trees beside the street
        # (10-17 m away) are not placed symmetrically, so compare cells nearer than 10 m, off the three
        # outermost columns on each side (the drone weaves toward them).
        depth_a, depth_b = mirror_features(a)[:144].reshape(9, 16), b[:144].reshape(9, 16)
        near = (depth_a < -1 / 3) & (depth_b < -1 / 3)
        near[:, :3] = near[:, -3:] = False
        assert np.abs(depth_a - depth_b)[near].max() < 0.05
    # The check has teeth: the off-centre car makes the unmirrored frames differ.
    assert max(np.abs(a[:144] - b[:144]).max() for a, b in zip(original, mirrored)) > 0.3


def test_mirroring_twice_is_the_identity_and_swaps_left_and_right():
    x = np.random.default_rng(0).normal(size=(7, 480)).astype(np.float32)
    assert np.array_equal(mirror_features(mirror_features(x)), x)
    assert MIRRORED_PAPER_ACTION[PaperAction.LEFT] == PaperAction.RIGHT
    assert MIRRORED_PAPER_ACTION[PaperAction.RIGHT] == PaperAction.LEFT
    for action in PaperAction:
        mirrored = paper_action_to_velocity(MIRRORED_PAPER_ACTION[action])
        assert np.allclose(mirrored, paper_action_to_velocity(action) * [1, -1, -1])


def test_batch_mirror_changes_only_the_chosen_rows():
    x = np.random.default_rng(1).normal(size=(6, 320)).astype(np.float32)
    actions = torch.tensor([0, 1, 2, 3, 0, 2])
    rows = torch.tensor([True, False, True, False, True, False])
    features, mirrored_actions = _BatchMirror(320)(torch.from_numpy(x), actions, rows)
    assert np.array_equal(features.numpy()[~rows.numpy()], x[~rows.numpy()])
    assert np.allclose(features.numpy()[rows.numpy()], mirror_features(x[rows.numpy()]))
    assert mirrored_actions.tolist() == [2, 1, 0, 3, 2, 2]
