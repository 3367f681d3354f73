import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from monoavoid import PAPER_ENV_ID, VELOCITY_ENV_ID
from monoavoid.sim.actions import velocity_action
from monoavoid.sim.env import StreetCourseEnv
from monoavoid.sim.wrappers import PaperActions


@pytest.mark.parametrize("env_id", [VELOCITY_ENV_ID, PAPER_ENV_ID])
def test_check_env_passes_with_warnings_as_errors(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env.unwrapped)  # the render check included
    finally:
        env.close()


def test_render_frames_are_rgb_at_the_control_rate():
    env = gym.make(VELOCITY_ENV_ID, render_mode="rgb_array", control_dt_s=0.05)
    try:
        assert env.metadata["render_fps"] == 20  # one frame per control step
        env.reset(seed=0)
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 10
    finally:
        env.close()
    assert gym.make(VELOCITY_ENV_ID).metadata["render_fps"] == 10


@pytest.mark.parametrize("mode", ["sync", pytest.param("async", marks=pytest.mark.slow)])
def test_make_vec_steps_two_envs_like_two_single_envs(mode):
    actions = np.array([[0.75, 0.1, 0.0], [0.5, -0.2, 0.0]], np.float32)
    # Async workers are spawned: a GL context does not survive fork() (policy/training.py does the same).
    kwargs = {"vector_kwargs": {"context": "spawn"}} if mode == "async" else {}
    vec = gym.make_vec(VELOCITY_ENV_ID, num_envs=2, vectorization_mode=mode, **kwargs)
    try:
        obs, _ = vec.reset(seed=[5, 6])
        assert obs["image"].shape == (2, 144, 256, 3) and obs["depth"].shape == (2, 9, 16)
        for _ in range(3):
            obs, rewards, _terminated, _truncated, _ = vec.step(actions)
    finally:
        vec.close()
    for i, seed in enumerate((5, 6)):
        single = StreetCourseEnv()
        try:
            expected, _ = single.reset(seed=seed)
            for _ in range(3):
                expected, reward, *_ = single.step(actions[i])
        finally:
            single.close()
        assert np.array_equal(obs["kinematics"][i], expected["kinematics"])
        assert np.array_equal(obs["image"][i], expected["image"]) and rewards[i] == pytest.approx(reward)


def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    images, kin = [obs["image"]], [obs["kinematics"]]
    for action in actions:
        obs, _, terminated, truncated, _ = env.step(action)
        images.append(obs["image"])
        kin.append(obs["kinematics"])
        if terminated or truncated:
            break
    return np.stack(images), np.stack(kin)


def test_same_seed_gives_identical_rollouts_and_images():
    rng = np.random.default_rng(3)
    actions = [velocity_action(3.0, rng.uniform(-1, 1)) for _ in range(50)]
    a, b = StreetCourseEnv(), StreetCourseEnv()
    try:
        images_a, kin_a = _rollout(a, 0, actions)
        images_b, kin_b = _rollout(b, 0, actions)
    finally:
        a.close()
        b.close()
    assert images_a.shape[0] == 51
    assert np.array_equal(images_a, images_b)
    assert np.array_equal(kin_a, kin_b)


def test_seed_zero_is_a_real_seed(env):
    env.reset(seed=0)
    cars0 = [c.y_m for c in env.layout.cars]
    env.reset(seed=0)
    assert [c.y_m for c in env.layout.cars] == cars0
    env.reset(seed=1)
    assert [c.y_m for c in env.layout.cars] != cars0
    env.reset(seed=None)
    assert [c.y_m for c in env.layout.cars] != cars0


def test_frames_are_not_blank_and_courses_look_different(env):
    first, _ = env.reset(seed=5)
    second, _ = env.reset(seed=6)
    assert first["image"].std() > 20  # a real picture, not a black or flat frame
    assert np.abs(first["image"].astype(int) - second["image"].astype(int)).mean() > 3


def test_pickle_round_trip_continues_identically():
    env = StreetCourseEnv()
    try:
        env.reset(seed=11)
        for _ in range(5):
            env.step(velocity_action(3.0, 0.5, 0.0))
        clone = pickle.loads(pickle.dumps(env))
        action = velocity_action(2.0, -1.0, 0.1)
        for _ in range(5):
            obs_a, r_a, *_ = env.step(action)
            obs_b, r_b, *_ = clone.step(action)
        assert r_a == r_b
        assert np.array_equal(obs_a["kinematics"], obs_b["kinematics"])
        assert np.array_equal(obs_a["image"], obs_b["image"])
        clone.close()
    finally:
        env.close()



def test_pickling_keeps_the_movers_place_and_the_noise_and_works_before_any_reset():
    env = StreetCourseEnv(course="noisy-odometry")
    try:
        pickle.loads(pickle.dumps(env)).close()  # no course yet: nothing to restore, nothing to fail on
        env.reset(seed=4)
        env.step(velocity_action(3.0, 0.0, 0.0))
        env._props_started_s = [1.5] * len(env._props_started_s)  # as if a person had started crossing
        clone = pickle.loads(pickle.dumps(env))
        assert clone._props_started_s == env._props_started_s
        action = velocity_action(3.0, 0.2, 0.0)
        assert np.array_equal(env.step(action)[0]["kinematics"], clone.step(action)[0]["kinematics"])  # same noise
        clone.close()
    finally:
        env.close()


def test_the_next_unseeded_course_does_not_depend_on_how_long_the_last_episode_flew():
    def next_course(steps):
        env = StreetCourseEnv(course="noisy-odometry")  # odometry noise drawn every step
        try:
            env.reset(seed=9)
            for _ in range(steps):
                env.step(velocity_action(3.0, 0.0, 0.0))
            env.reset()
            return env.layout.cars
        finally:
            env.close()

    assert next_course(1) == next_course(6)

@pytest.mark.parametrize(
    "action, message",
    [
        (np.array([1.5, 0.0, 0.0], np.float32), "outside the action space"),
        (np.array([1.0, 0.0], np.float32), "3 finite numbers"),
        (np.array([np.nan, 0.0, 0.0], np.float32), "3 finite numbers"),
    ],
)
def test_action_outside_the_space_is_a_clear_error(env, action, message):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)


def test_discrete_action_out_of_range_is_a_clear_error():
    env = gym.make(PAPER_ENV_ID).unwrapped
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"integer in 0..3"):
            env.step(7)
    finally:
        env.close()


def test_step_before_reset_and_after_end_are_clear_errors():
    env = StreetCourseEnv()
    try:
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(3, np.float32))
        env.reset(seed=0, options={"car_lateral_m": [0, 3.5, -3.5, 3.5, -3.5, 3.5]})
        terminated = False
        for _ in range(200):  # straight at 3 m/s into the first car
            *_, terminated, truncated, info = env.step(velocity_action(3.0))
            if terminated or truncated:
                break
        assert terminated and info["outcome"] == "collision"
        with pytest.raises(RuntimeError, match=r"episode has ended \(collision\); call reset\(\)"):
            env.step(velocity_action(3.0))
        env.reset(seed=0)  # and a reset starts a new one
        env.step(velocity_action(3.0))
    finally:
        env.close()
        env.close()  # twice is safe


def test_registered_discrete_env_matches_wrapper_over_velocity_env():
    registered = gym.make(PAPER_ENV_ID).unwrapped
    wrapped = PaperActions(StreetCourseEnv())
    try:
        actions = [0, 0, 1, 2, 2, 3, 1, 1, 0, 1]
        _, kin_a = _rollout(registered, 4, actions)
        _, kin_b = _rollout(wrapped, 4, actions)
        assert np.array_equal(kin_a, kin_b)
    finally:
        registered.close()
        wrapped.close()


def test_paper_actions_move_the_drone_the_right_way():
    env = gym.make(PAPER_ENV_ID).unwrapped
    try:
        for action, sign in ((0, 1.0), (2, -1.0)):
            env.reset(seed=0, options={"car_lateral_m": [3.5, -3.5] * 3})
            for _ in range(15):
                _, _, _, _, info = env.step(action)
            assert sign * info["y_m"] > 0.7  # LEFT is +y, RIGHT is -y (0.78 m/s for 1.5 s, less the lag)
            assert info["x_m"] > 3.0
        env.reset(seed=0)
        for _ in range(15):
            _, _, _, _, info = env.step(3)  # REVERSE: -0.5 m/s
        assert -1.0 < info["x_m"] < -0.3
    finally:
        env.close()


def test_the_command_line_and_the_registry_do_not_import_torch():
    """`monoavoid --help`, argument errors and the registry stay fast: torch (~200 MB) loads with a network."""
    code = "import monoavoid.cli, monoavoid.registry, sys; monoavoid.registry.list_weights(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_sim_package_does_not_import_torch():
    code = "import monoavoid.sim, monoavoid.sim.rollout, monoavoid.sim.pilots, sys; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_depth_estimate_wrapper_adds_the_estimate_and_checks_its_shape():
    from monoavoid.sim.wrappers import DepthEstimate

    calls = []

    def halve_true_depth(images):  # a stand-in estimator: any (B, H, W, 3) -> (B, 9, 16) callable plugs in
        calls.append(images.shape)
        return np.full((images.shape[0], 9, 16), 12.5, np.float32)

    env = DepthEstimate(StreetCourseEnv(), halve_true_depth)
    try:
        obs, _ = env.reset(seed=0)
        assert calls == [(1, 144, 256, 3)]
        assert obs["depth_estimate"].shape == (9, 16) and np.all(obs["depth_estimate"] == 12.5)
        assert env.observation_space.contains(obs)
        env.estimator = lambda images: np.zeros((1, 3, 3), np.float32)
        with pytest.raises(ValueError, match=r"returned shape \(1, 3, 3\), expected \(1, 9, 16\)"):
            env.step(velocity_action(3.0))
    finally:
        env.close()


def test_vector_depth_estimate_runs_one_batched_call_per_step():
    from monoavoid.sim.wrappers import VectorDepthEstimate

    batches = []

    def estimator(images):
        batches.append(images.shape[0])
        return np.full((images.shape[0], 9, 16), 7.0, np.float32)

    envs = VectorDepthEstimate(gym.vector.SyncVectorEnv([lambda: StreetCourseEnv(), lambda: StreetCourseEnv()]), estimator)
    try:
        obs, _ = envs.reset(seed=[1, 2])
        obs, *_ = envs.step(np.stack([velocity_action(3.0), velocity_action(3.0)]))
        assert batches == [2, 2]
        assert obs["depth_estimate"].shape == (2, 9, 16) and obs["depth"].shape == (2, 9, 16)
    finally:
        envs.close()


def test_an_unstabilised_camera_rolls_with_the_drone():
    from monoavoid.sim.config import CameraConfig, EnvConfig

    env = StreetCourseEnv(EnvConfig(camera=CameraConfig(gimbal_stabilised=False)))
    try:
        env.reset(seed=0)
        renderer = env.renderer
        renderer.place_front_camera(env.data, np.zeros(3), roll=0.3, pitch=0.0, yaw=0.0)
        up = env.data.cam_xmat[renderer.front_id].reshape(3, 3)[:, 1]
        # the body's up after a roll of +0.3 rad about +x (right wing down) tips right (-y), here with the
        # camera's upward tilt t: (-cos r sin t, -sin r, cos r cos t)
        t, r = np.radians(env.config.camera.pitch_up_deg), 0.3
        np.testing.assert_allclose(up, [-np.cos(r) * np.sin(t), -np.sin(r), np.cos(r) * np.cos(t)], atol=1e-6)
    finally:
        env.close()


def test_gym_make_takes_a_whole_config_and_keeps_the_ids_action_mode():
    from monoavoid.sim.config import EnvConfig

    for env_id, space in ((PAPER_ENV_ID, gym.spaces.Discrete), (VELOCITY_ENV_ID, gym.spaces.Box)):
        env = gym.make(env_id, config=EnvConfig())
        assert isinstance(env.action_space, space)
        env.close()
    with pytest.raises(ValueError, match="not both"):
        StreetCourseEnv(EnvConfig(), course="dense")
