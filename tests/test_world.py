"""More of the world (course files): props with real geometry and depth, movers, per-episode density, track
width and fog, and the paper's course left draw for draw as it was."""

from __future__ import annotations

import numpy as np
import pytest

from monoavoid.sim.config import CourseConfig, EnvConfig
from monoavoid.sim.course import PROP_KINDS, sample_layout
from monoavoid.sim.courses import load_course
from monoavoid.sim.env import StreetCourseEnv

FORWARD = np.array([1.0, 0.0, 0.0], np.float32)  # 3 m/s straight down the street


def _draw(course: CourseConfig, seed: int):
    return sample_layout(course, np.random.default_rng(seed), n_plans=6, n_facades=4, n_roads=3)


def test_added_draws_leave_the_papers_draws_as_they_were():
    paper = CourseConfig()
    busy = load_course("obstacles").course
    for seed in range(20):
        a, b = _draw(paper, seed), _draw(busy, seed)
        assert a.cars == b.cars and a.street_plan == b.street_plan and a.sun_azimuth_deg == b.sun_azimuth_deg
        assert not a.props and 1 <= len(b.props) <= 6  # fewer than drawn where a truck finds no gap


@pytest.mark.parametrize("name", ["obstacles", "clutter", "moving", "mix"])
def test_drawn_props_keep_their_gap_along_the_street_and_stay_on_the_track(name):
    course = load_course(name).course
    for seed in range(40):
        layout = _draw(course, seed)
        intervals = [(c.x_m - c.spec.length_m / 2, c.x_m + c.spec.length_m / 2) for c in layout.cars_in_use()]
        for prop in layout.props:
            half_l, half_w = PROP_KINDS[prop.kind].length_m / 2, PROP_KINDS[prop.kind].width_m / 2
            assert abs(prop.y_m) + half_w <= layout.track_half_width_m + 1e-9
            assert all(prop.x_m + half_l + course.min_gap_m <= a + 1e-9 or prop.x_m - half_l - course.min_gap_m
                       >= b - 1e-9 for a, b in intervals), (seed, prop)
            intervals.append((prop.x_m - half_l, prop.x_m + half_l))


def test_the_mix_draws_density_width_light_and_fog_per_episode():
    course = load_course("mix").course
    layouts = [_draw(course, seed) for seed in range(60)]
    cars = {len(layout.cars_in_use()) for layout in layouts}
    widths = [layout.track_half_width_m for layout in layouts]
    foggy = [layout.fog_visibility_m for layout in layouts if layout.fog_visibility_m > 0]
    assert min(cars) <= 5 and max(cars) >= 10
    assert 3.5 <= min(widths) < 4.0 and 4.5 < max(widths) <= 5.0
    assert 8 <= len(foggy) <= 30 and all(25 <= v <= 80 for v in foggy)
    assert {p.kind for layout in layouts for p in layout.props} == set(PROP_KINDS)
    assert any(p.moving for layout in layouts for p in layout.props)


@pytest.mark.parametrize("kind", [k if k == "post" else pytest.param(k, marks=pytest.mark.slow) for k in PROP_KINDS])
def test_each_prop_kind_is_seen_in_the_true_depth_and_collided_with(kind):
    bare = StreetCourseEnv(car_x_m=(90.0,))
    without = bare.reset(seed=0)[0]["depth"]
    bare.close()
    env = StreetCourseEnv(car_x_m=(90.0,), fixed_props=((kind, 8.0, 0.0),))
    try:
        obs, _ = env.reset(seed=0)
        front = 8.0 - PROP_KINDS[kind].length_m / 2
        changed = obs["depth"] < without - 0.05
        assert changed.sum() >= 2 and np.all(np.abs(obs["depth"][changed] - front) < 0.6), kind  # its face
        for _ in range(60):
            obs, _, terminated, _, info = env.step(FORWARD)
            if terminated:
                break
        assert info["outcome"] == "collision" and info["collision_with"].startswith(f"prop_{kind}")
    finally:
        env.close()


def test_a_crossing_person_starts_when_the_drone_comes_near_and_stops_across_the_street():
    env = StreetCourseEnv(car_x_m=(90.0,), fixed_props=(("person", 30.0, 3.0, True),))
    try:
        env.reset(seed=0)
        person = env.layout.props[0]
        mocap = env._prop_mocaps[0]
        xs, ys = [], []
        x = 0.0
        for _ in range(120):  # fly until the person is 3 m short of setting off, then hover and watch
            action = FORWARD if x < 30.0 - person.trigger_m + 1.0 else np.zeros(3, np.float32)
            _, _, terminated, _, info = env.step(action)
            x = info["x_m"]
            xs.append(info["x_m"])
            ys.append(float(env.data.mocap_pos[mocap, 1]))
            if terminated:
                break
        started = next(i for i, y in enumerate(ys) if y != 3.0)
        near = 30.0 - person.trigger_m
        assert near <= xs[started - 1] < near + 0.7  # it sets off within two steps of the drone coming near
        assert person.end_y_m is not None and person.end_y_m < 0
        assert min(ys) == pytest.approx(person.end_y_m, abs=1e-9)  # it crossed and stopped there
    finally:
        env.close()


def test_the_episode_track_width_ends_the_episode_and_is_observed():
    config = EnvConfig(course=CourseConfig(track_half_width_range_m=(3.5, 4.0), car_lateral_range_m=3.0,
                                           car_x_m=(90.0,)))
    env = StreetCourseEnv(config)
    try:
        obs, _ = env.reset(seed=3)
        width = env.layout.track_half_width_m
        assert 3.5 <= width <= 4.0 and obs["track_half_width"][0] == pytest.approx(width)
        for _ in range(60):
            _, _, terminated, _, info = env.step(np.array([0.0, 1.0, 0.0], np.float32))  # straight left
            if terminated:
                break
        assert info["outcome"] == "out_of_bounds" and width < info["y_m"] < width + 0.2
    finally:
        env.close()


def test_each_episode_is_drawn_in_its_own_fog_whatever_came_before():
    """MuJoCo copies fog distances into the GL context when it is made: an episode's image must not depend on the
    episodes before it (the first mix data set was collected with the first episode's fog everywhere)."""
    config = EnvConfig(course=CourseConfig(fog_probability=0.7, fog_visibility_range_m=(5.0, 60.0)))
    env = StreetCourseEnv(config)
    try:
        images = {seed: env.reset(seed=seed)[0]["image"] for seed in range(6)}
        fogs = {seed: env.layout.fog_visibility_m for seed in range(6) if env.reset(seed=seed) is not None}
    finally:
        env.close()
    assert len(set(fogs.values())) >= 3  # clear and at least two visibilities among them
    for seed in (3, 5):
        fresh = StreetCourseEnv(config)
        try:
            assert np.array_equal(fresh.reset(seed=seed)[0]["image"], images[seed]), (seed, fogs[seed])
        finally:
            fresh.close()


def test_fog_is_drawn_per_episode_and_only_the_image_changes():
    config = EnvConfig(course=CourseConfig(fog_probability=0.5, fog_visibility_range_m=(20.0, 30.0)))
    env = StreetCourseEnv(config)
    try:
        seen = {}
        for seed in range(12):
            obs, _ = env.reset(seed=seed)
            seen[env.layout.fog_visibility_m > 0] = (obs["image"].astype(float), obs["depth"])
            if len(seen) == 2:
                break
        assert set(seen) == {True, False}
        foggy, clear = seen[True][0], seen[False][0]
        assert foggy[:40].std() < clear[:40].std()  # the far street fades into the fog colour
    finally:
        env.close()


def test_a_restored_snapshot_replays_the_same_flight_movers_and_noise_included():
    config = EnvConfig(kinematics_noise_std=0.05,
                       course=CourseConfig(car_x_m=(25.0,), fixed_props=(("person", 16.0, 2.5, True),)))
    env = StreetCourseEnv(config)
    try:
        env.reset(seed=4)
        for _ in range(15):
            env.step(FORWARD)
        mark = env.snapshot()
        swerve = np.array([0.8, 0.6, 0.0], np.float32)

        def branch():
            out = []
            for _ in range(25):
                obs, reward, terminated, _, info = env.step(swerve)
                out.append((info["x_m"], info["y_m"], obs["kinematics"].copy(), float(env.data.mocap_pos[-1, 1]),
                            reward))
                if terminated:
                    break
            return out

        first = branch()
        env.restore(mark)
        second = branch()
        assert len(first) == len(second)
        for a, b in zip(first, second, strict=True):
            assert a[:2] == b[:2] and np.array_equal(a[2], b[2]) and a[3:] == b[3:]
        env.reset(seed=5)
        with pytest.raises(ValueError, match="snapshot of the current episode"):
            env.restore(mark)
    finally:
        env.close()
