"""Course files: a TOML spec of the course, drone, camera and env, validated key by key; the shipped suite."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from monoavoid import VELOCITY_ENV_ID
from monoavoid.cli import main
from monoavoid.sim.config import EnvConfig
from monoavoid.sim.courses import SUITE, CourseFileError, course_from_dict, list_courses, load_course

USER_COURSE = """
# a user's street: nine cars, a narrower track, fog, a little odometry noise
description = "nine cars in fog"
[course]
car_x_m = [12, 22, 32, 42, 52, 62, 72, 82, 92]
track_half_width_m = 4.5
fog_visibility_m = 35
[drone]
max_tilt_deg = 30
[env]
kinematics_noise_std = 0.02
"""


def test_every_suite_course_is_shipped_and_the_paper_course_is_the_default():
    assert set(SUITE) <= set(list_courses()) and SUITE[0] == "paper"
    assert load_course("paper") == EnvConfig()  # the reference row flies exactly the paper's course


def test_a_user_course_file_sets_every_section(tmp_path):
    path = tmp_path / "my_street.toml"
    path.write_text(USER_COURSE)
    config = load_course(path)
    assert config.course.car_x_m == (12, 22, 32, 42, 52, 62, 72, 82, 92) and config.course.name == "my_street"
    assert config.course.track_half_width_m == 4.5 and config.course.fog_visibility_m == 35.0
    assert config.drone.max_tilt_deg == 30 and config.kinematics_noise_std == 0.02
    assert config.camera == EnvConfig().camera  # what the file leaves out keeps the paper's value


@pytest.mark.parametrize(("text", "message"), [
    ("[course]\ncars = 9", r"\[course\] unknown key 'cars'; valid: .*car_x_m"),
    ("[weather]\nrain = 1", r"unknown key 'weather' at the top level"),
    ("[course]\nlength_m = 'long'", r"\[course\] length_m: expected float, got 'long'"),
    ("[course]\ncar_x_m = [20, 'x']", r"\[course\] car_x_m: expected"),
    ("[course]\ntrack_half_width_m = -1", r"\[course\] track_half_width_m: must be positive"),
    ("[env]\nkinematics_noise_std = nan", r"\[env\] kinematics_noise_std: must be finite"),
    ("[course]\nlighting = 'noon'", r"\[course\] lighting: must be one of daylight, overcast, dusk, random"),
    ("[course\nlength_m = 3", r"not valid TOML"),
    ("[camera]\nwidth_px = 256.5", r"\[camera\] width_px: expected int"),
    ("[course]\nprop_kinds = ['post', 'tank']", r"\[course\] prop_kinds: unknown kind \['tank'\]"),
    ("[course]\nprop_count = [3, 1]\nprop_kinds = ['bin']", r"\[course\] prop_count: must be \(lo, hi\)"),
    ("[course]\nprop_count = [1, 2]", r"\[course\] prop_kinds: prop_count \[1, 2\] draws props"),
    ("[course]\ncar_count = [2, 9]", r"\[course\] car_count: hi must not exceed the 6 cars"),
    ("[course]\nfixed_props = [{kind = 'van', x_m = 50, y_m = 9}]", r"\[course\] fixed_props: entry 0: must stand"),
    ("[course]\nfixed_props = [{kind = 'van', x = 50, y_m = 0}]", r"\[course\] fixed_props: entry 0: unknown key"),
    ("[course]\nfixed_props = ['van']", r"\[course\] fixed_props: expected a list of tables"),
    ("[course]\nfixed_props = [{kind = ['van'], x_m = 50, y_m = 0}]", r"\[course\] fixed_props: entry 0 must be"),
    ("[course]\nfog_probability = 0.5", r"\[course\] fog_visibility_range_m: fog_probability > 0 needs"),
    ("[course]\ntrack_half_width_range_m = [3, 7]", r"\[course\] track_half_width_range_m: must lie in"),
    # accepted but ignored, or accepted then failing at reset, before (review 2026-12-18)
    ("[env]\naction_mode = 'discrete'", r"\[env\] action_mode: not a course setting"),
    ("description = 5", r"description: expected a string"),
    ("[course]\nlength_m = 5\ncar_x_m = []\nprop_kinds = ['bin']\nprop_count = [2, 2]",
     r"\[course\] length_m: drawn props stand between"),
    ("[course]\nfixed_props = [{kind = 'person', x_m = 50, y_m = 1, moving = 'no'}]",
     r"fixed_props: entry 0: moving must be true or false"),
    ("[course]\nfixed_props = [{kind = 'truck', x_m = 50, y_m = 1, moving = true}]",
     r"fixed_props: entry 0: only person and van props move"),
    ("[course]\nmin_gap_m = 1000\nprop_kinds = ['bin']\nprop_count = [1, 2]", r"\[course\] min_gap_m: must be shorter"),
    ("[course]\nfog_visibility_range_m = [20, 40]", r"fog_visibility_range_m: is drawn from only on foggy episodes"),
    ("[course]\nfog_probability = 0.5\nfog_visibility_range_m = [0.5, 1]", r"fog_visibility_range_m: lo must be >= 2"),
    ("[course]\nmoving_fraction = 0.5\nprop_kinds = ['bin']\nprop_count = [1, 2]",
     r"\[course\] moving_fraction: only person and van props move"),
    ("[course]\ntrack_half_width_range_m = [2, 5]\ncar_lateral_range_m = 1.0\n"
     "fixed_props = [{kind = 'post', x_m = 50, y_m = 4.5}]", r"fixed_props: entry 0: must stand on the track of every"),
    ("[course]\ncar_x_m = [-30, 500, 20, 20]", r"\[course\] car_x_m: every car must stand on the street"),
])
def test_an_invalid_course_file_is_one_line_naming_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(CourseFileError, match=message) as error:
        load_course(path)
    assert str(path) in str(error.value) and "\n" not in str(error.value)


def test_prop_keys_are_checked_only_where_props_are_drawn():
    # a 3 m track keeps the default prop_lateral_range_m (3.5 m) harmlessly when it draws no props
    config = course_from_dict({"course": {"track_half_width_m": 3.0, "car_lateral_range_m": 2.0}}, "t.toml")
    assert config.course.track_half_width_m == 3.0
    with pytest.raises(CourseFileError, match=r"prop_lateral_range_m: must lie in \[0, track_half_width_m = 3.0\]"):
        course_from_dict({"course": {"track_half_width_m": 3.0, "car_lateral_range_m": 2.0, "prop_kinds": ["bin"],
                                     "prop_count": [1, 2]}}, "t.toml")


def test_unknown_course_names_list_the_shipped_ones():
    with pytest.raises(CourseFileError, match=r"no course named 'moon'; shipped: clutter, dense, dusk"):
        load_course("moon")


def test_gym_make_takes_a_course_and_overrides_on_top():
    env = gym.make(VELOCITY_ENV_ID, course="dense", collision_penalty=30)
    try:
        config = env.unwrapped.config
        assert len(config.course.car_x_m) == 12 and config.course.name == "dense" and config.collision_penalty == 30
        env.reset(seed=0)
        assert len(env.unwrapped.layout.cars) == 12
    finally:
        env.close()


def test_light_presets_keep_the_paper_layout_and_fog_hides_only_the_image():
    images = {}
    for course in ("paper", "dusk", "fog"):
        env = gym.make(VELOCITY_ENV_ID, course=course)
        try:
            obs, _ = env.reset(seed=4)
            images[course] = (obs["image"].astype(float), obs["depth"], env.unwrapped.layout.cars)
        finally:
            env.close()
    paper, dusk, fog = images["paper"], images["dusk"], images["fog"]
    assert dusk[2] == paper[2] == fog[2]  # the same cars, draw for draw
    assert dusk[0].mean() < 0.85 * paper[0].mean()  # darker
    assert np.array_equal(fog[1], paper[1])  # the true depth is unchanged
    # Fog washes out what is far and leaves what is near: the change per 16x16 block grows with its depth.
    change = np.abs(fog[0] - paper[0]).mean(axis=2).reshape(9, 16, 16, 16).mean(axis=(1, 3))  # [9, 16]
    assert change[paper[1] > 20].mean() > 3 * change[paper[1] < 6].mean()


@pytest.mark.slow
def test_evaluate_flies_a_user_course_and_records_it(tmp_path):
    path = tmp_path / "my_street.toml"
    path.write_text(USER_COURSE)
    out = tmp_path / "summary.json"
    assert main(["evaluate", "--system", "straight", "--depth", "true", "--course", str(path), "--episodes", "2",
                 "--workers", "1", "--json", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert summary["course"] == str(path) and summary["course_config"]["course"]["name"] == "my_street"
    assert summary["course_config"]["course"]["car_x_m"][0] == 12.0


def test_a_bad_course_file_ends_the_command_with_one_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[course]\ncars = 9\n")
    assert main(["evaluate", "--system", "straight", "--course", str(path), "--episodes", "1"]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("monoavoid evaluate: error:")]
    assert len(errors) == 1 and "cars" in errors[0] and str(path) in errors[0]


@pytest.mark.slow
def test_demo_flies_a_user_course(tmp_path):
    path = tmp_path / "my_street.toml"
    path.write_text(USER_COURSE)
    assert main(["demo", "--system", "expert-only", "--depth", "true", "--course", str(path), "--out", str(tmp_path),
                 "--format", "gif"]) == 0
    summary = json.loads((tmp_path / "demo_expert-only_my_street_true_seed0.json").read_text())  # named by course
    assert summary["system_config"]["course"] == str(path) and summary["frames"] == summary["steps"]
    assert summary["course_config"]["course"]["track_half_width_m"] == 4.5  # every value, not only the name
    assert summary["track_half_width_m"] == 4.5


def test_a_recorded_episode_keeps_the_track_width_it_drew():
    from monoavoid.sim.env import StreetCourseEnv
    from monoavoid.sim.pilots import StraightPilot
    from monoavoid.sim.rollout import rollout

    drawn_width = {"track_half_width_range_m": [3.0, 3.5], "car_lateral_range_m": 1.0, "length_m": 20, "car_x_m": [15]}
    env = StreetCourseEnv(config=course_from_dict({"course": drawn_width}, "t.toml"))
    try:
        row = rollout(env, StraightPilot(), 7, record=True)
    finally:
        env.close()
    assert row["track_half_width_m"] == env.layout.track_half_width_m and 3.0 <= row["track_half_width_m"] <= 3.5


@pytest.mark.slow
def test_evaluate_suite_writes_a_table_per_course_on_paired_seeds(tmp_path):
    assert main(["evaluate-suite", "--system", "straight", "--depth", "true", "--episodes", "3", "--workers", "1",
                 "--courses", "paper", "narrow", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "straight_suite.json").read_text())
    assert list(result["per_course"]) == ["paper", "narrow"]
    assert (tmp_path / "straight_suite.png").stat().st_size > 5_000
    table = (tmp_path / "straight_suite.md").read_text()
    assert "| paper | 3 |" in table and "| narrow | 3 |" in table and "reference" in table
    assert "change vs paper" in table and table.splitlines()[2].endswith("| - |")  # true depth: no CNN error
    for name in ("paper", "narrow"):
        rows = (tmp_path / f"straight_{name}.csv").read_text().splitlines()[1:]
        assert [row.split(",")[0] for row in rows] == ["30000000", "30000001", "30000002"]  # the same seeds
    # A later invocation for other courses into the same folder keeps the earlier ones in its table ...
    assert main(["evaluate-suite", "--system", "straight", "--depth", "true", "--episodes", "3", "--workers", "1",
                 "--courses", "paper", "dusk", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "straight_suite.json").read_text())
    assert list(result["per_course"]) == result["courses"] == ["paper", "narrow", "dusk"]  # the suite's order
    assert "| narrow | 3 |" in (tmp_path / "straight_suite.md").read_text()
    # ... but not those flown with other settings: another system setting, or fewer courses a course
    assert main(["evaluate-suite", "--system", "straight", "--depth", "true", "--episodes", "3", "--workers", "1",
                 "--courses", "paper", "--out", str(tmp_path / "other")]) == 0
    for name in ("narrow", "dusk"):  # rows of the same system on another depth source, as if flown so
        for suffix in (".json", ".csv", ".csv.settings.json"):
            text = (tmp_path / f"straight_{name}{suffix}").read_text()
            (tmp_path / "other" / f"straight_{name}{suffix}").write_text(
                text.replace('"depth": "true"', '"depth": "estimated"') if name == "dusk" else text)
    assert main(["evaluate-suite", "--system", "straight", "--depth", "true", "--episodes", "3", "--workers", "1",
                 "--courses", "paper", "--out", str(tmp_path / "other")]) == 0
    assert list(json.loads((tmp_path / "other" / "straight_suite.json").read_text())["per_course"]) == \
        ["paper", "narrow"]
    assert main(["evaluate-suite", "--system", "straight", "--depth", "true", "--episodes", "2", "--workers", "1",
                 "--courses", "paper", "--out", str(tmp_path)]) == 0
    assert list(json.loads((tmp_path / "straight_suite.json").read_text())["per_course"]) == ["paper"]


EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "example_course.toml"


def test_the_documented_example_course_places_a_truck_and_two_posts_in_fog():
    config = load_course(EXAMPLE)
    assert len(config.course.car_x_m) == 9 and config.course.track_half_width_m == 4.5
    assert sorted(p[0] for p in config.course.fixed_props) == ["post", "post", "truck"]
    assert config.course.fog_visibility_m == 45 and config.course.name == "example_course"


CROWDED = Path(__file__).resolve().parents[1] / "extras" / "courses" / "crowded.toml"


def test_the_crowded_fine_tune_course_is_the_family_with_more_obstacles_and_nothing_else_changed():
    import dataclasses

    crowded, family = load_course(CROWDED).course, load_course("mix").course
    assert (crowded.car_count, crowded.prop_count, crowded.moving_fraction) == ((6, 12), (1, 5), 0.5)
    changed = {f.name for f in dataclasses.fields(family) if getattr(family, f.name) != getattr(crowded, f.name)}
    assert changed == {"name", "car_count", "prop_count", "moving_fraction"}


@pytest.mark.slow
def test_the_example_course_runs_through_evaluate_and_demo_unchanged(tmp_path):
    summary = tmp_path / "eval.json"
    assert main(["evaluate", "--system", "straight", "--depth", "true", "--course", str(EXAMPLE), "--episodes", "2",
                 "--workers", "1", "--json", str(summary)]) == 0
    assert json.loads(summary.read_text())["course"] == str(EXAMPLE)
    assert main(["demo", "--system", "straight", "--depth", "true", "--course", str(EXAMPLE), "--seed", "3",
                 "--out", str(tmp_path / "demo"), "--format", "gif"]) == 0
    demo = json.loads(next((tmp_path / "demo").glob("*.json")).read_text())
    assert demo["system_config"]["course"] == str(EXAMPLE)


def test_suite_table_puts_systems_side_by_side_with_a_paired_comparison(tmp_path, capsys):
    import csv

    from monoavoid.system.evaluation import FIELDS
    from monoavoid.system.suite import SuiteRun, compare_suites

    def write(folder, system, course, outcomes):
        path = tmp_path / folder / f"{system}_{course}.csv"
        path.parent.mkdir(exist_ok=True)
        with open(path, "w", newline="") as handle:
            writer = csv.DictWriter(handle, FIELDS)
            writer.writeheader()
            writer.writerows({**dict.fromkeys(FIELDS, "0"), "seed": i, "outcome": o, "error": ""}
                             for i, o in enumerate(outcomes))
        return path

    write("a", "hybrid-expert", "paper", ["completed"] * 4)
    write("a", "hybrid-expert", "dense", ["completed", "collision", "completed", "out_of_bounds"])
    write("b", "rl", "paper", ["completed", "completed", "collision", "completed"])
    write("b", "rl", "dense", ["collision", "collision", "completed", "completed"])
    runs = [SuiteRun.parse(f"{tmp_path / 'a'}:hybrid-expert"), SuiteRun.parse(f"RL={tmp_path / 'b'}:rl")]
    table = compare_suites(runs, ("paper", "dense", "fog"), versus=("hybrid-expert", "RL"))
    rows = {line.split(" | ")[0].strip("| "): line for line in table.splitlines()[2:]}
    assert "100.0 / 0.0 / 0.0 % (4)" in rows["paper"] and "75.0 / 25.0 / 0.0 % (4)" in rows["paper"]
    assert "50.0 / 25.0 / 25.0 % (4)" in rows["dense"]
    # paired: seeds 0..3 hybrid [1,0,1,0] - rl [0,0,1,1] = [1,0,0,-1]: mean 0, se 0.408
    assert rows["dense"].endswith("| +0.0 +- 40.8 |")
    assert rows["fog"] == "| fog | - | - | - |"
    # A run still flying (two courses and a half-written line) puts every column of that row on its seeds
    partial = write("c", "expert-only", "dense", ["completed", "completed"])
    partial.write_text(partial.read_text() + "2,coll")
    runs.append(SuiteRun.parse(f"{tmp_path / 'c'}:expert-only"))
    rows = {line.split(" | ")[0].strip("| "): line
            for line in compare_suites(runs, ("dense",), versus=("hybrid-expert", "RL")).splitlines()[2:]}
    assert "100.0 / 0.0 / 0.0 % (2)" in rows["dense"] and "50.0 / 50.0 / 0.0 % (2)" in rows["dense"]
    assert "0.0 / 100.0 / 0.0 % (2)" in rows["dense"] and rows["dense"].endswith("| +50.0 +- 50.0 |")
    with pytest.raises(ValueError, match="expected \\[LABEL=\\]DIR:SYSTEM"):
        SuiteRun.parse("out/suite")
    with pytest.raises(ValueError, match="both must be labels"):
        compare_suites(runs, ("paper",), versus=("hybrid-expert", "rl"))
    with pytest.raises(ValueError, match="two runs are labelled 'rl'"):  # one would have shown the other's figures
        compare_suites([SuiteRun.parse(f"{tmp_path / 'b'}:rl"), SuiteRun.parse(f"{tmp_path / 'a'}:rl")], ("paper",))
    with pytest.raises(CourseFileError, match="no course named 'densse'"):
        compare_suites(runs, ("densse",))
    assert main(["suite-table", f"{tmp_path / 'a'}:hybrid-expert", "--courses", "paper",
                 "--out", str(tmp_path / "t.md")]) == 0
    assert (tmp_path / "t.md").read_text().startswith("| course | hybrid-expert")


def test_collections_refuse_to_resume_on_an_edited_course_file(tmp_path):
    from monoavoid.perception.collection import MANIFEST, CollectConfig, _read_manifest
    from monoavoid.system.collect_collision import CollectCollisionConfig, _check_manifest

    course = tmp_path / "street.toml"
    course.write_text("[course]\ncar_x_m = [20, 40]\n")
    depth = CollectConfig(frames=8, course=str(course), out_dir=str(tmp_path / "depth"))
    (tmp_path / "depth").mkdir()
    (tmp_path / "depth" / MANIFEST).write_text(json.dumps(_read_manifest(tmp_path / "depth", depth)))
    collision = CollectCollisionConfig(pilot="straight", depth="true", episodes=2, course=str(course),
                                       out_dir=str(tmp_path / "collision"))
    (tmp_path / "collision").mkdir()
    _check_manifest(tmp_path / "collision", collision)
    _read_manifest(tmp_path / "depth", depth)  # unchanged: both resume
    _check_manifest(tmp_path / "collision", collision)
    course.write_text("[course]\ncar_x_m = [20, 60]\n")  # the same name, other cars
    with pytest.raises(ValueError, match="with other values \\(its file has changed"):
        _read_manifest(tmp_path / "depth", depth)
    with pytest.raises(ValueError, match="with other values \\(its file has changed"):
        _check_manifest(tmp_path / "collision", collision)
    (tmp_path / "collision" / "manifest.json").write_text('{"version": ')
    with pytest.raises(ValueError, match=r"manifest\.json is not valid JSON"):
        _check_manifest(tmp_path / "collision", collision)
