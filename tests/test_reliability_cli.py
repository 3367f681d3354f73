"""Fail clearly, fail safe (issue 21), at the command line and in the shared worker scheduler: bad input ends
fast with exit code 2 and a message naming it; a resume with other settings is refused; nothing hangs."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from monoavoid.cli import main
from monoavoid.system.workers import WorkerStartupError, run_tasks


def _cli(*args: str, timeout: float = 60) -> tuple[int, str, float]:
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "monoavoid.cli", *args], capture_output=True, text=True,
                         timeout=timeout)
    return out.returncode, out.stderr, time.perf_counter() - start


@pytest.mark.parametrize("threshold", ["1.5", "nan", "-0.1"])
def test_a_bad_threshold_is_refused_before_flying(threshold, capsys):
    assert main(["evaluate", "--system", "hybrid-expert", "--threshold", threshold, "--episodes", "1"]) == 2
    assert "threshold must lie in [0, 1]" in capsys.readouterr().err


@pytest.mark.parametrize("content", [None, pytest.param(b"", marks=pytest.mark.slow),
                                     pytest.param(b"not a safetensors file", marks=pytest.mark.slow)])
def test_missing_empty_or_corrupt_weights_end_fast_naming_the_file(tmp_path, content):
    weights = tmp_path / "policy.safetensors"
    if content is not None:
        weights.write_bytes(content)
    code, err, wall = _cli("evaluate", "--system", "rl", "--episodes", "2", "--workers", "2",
                           "--policy-weights", str(weights), "--json", str(tmp_path / "out.json"))
    assert code == 2 and str(weights) in err and wall < 30, (code, err, wall)
    assert "Traceback" not in err  # one line (beside the progress bar), not a traceback
    assert len([line for line in err.splitlines() if line.startswith("monoavoid evaluate: error:")]) == 1
    assert not (tmp_path / "out.json").exists()


def test_a_negative_seed_and_a_json_directory_are_refused(tmp_path, capsys):
    assert main(["evaluate", "--system", "straight", "--depth", "true", "--seed", "-5", "--episodes", "1"]) == 2
    assert "seed must be >= 0" in capsys.readouterr().err
    assert main(["evaluate", "--system", "straight", "--depth", "true", "--episodes", "1", "--json", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


@pytest.mark.parametrize("command", [["plot-episodes", "--system", "straight", "--depth", "true", "--seeds", "0"],
                                     ["depth-figure"], ["learning-curve", "src/monoavoid/weights/policy.safetensors"]])
def test_a_figure_path_that_is_not_an_image_is_refused_before_any_work(tmp_path, command, monkeypatch, capsys):
    import monoavoid.system.evaluation as evaluation

    def fly(*args, **kwargs):
        raise AssertionError("flew before checking --out")

    monkeypatch.setattr(evaluation, "record_episodes", fly)
    assert main([*command, "--out", str(tmp_path / "plots")]) == 2
    err = capsys.readouterr().err
    assert "a figure file is needed" in err and "plots/figure.png" in err
    assert not (tmp_path / "plots").exists()


@pytest.mark.slow
def test_a_resume_with_other_settings_is_refused(tmp_path, capsys):
    csv = tmp_path / "rows.csv"
    common = ["evaluate", "--depth", "true", "--episodes", "2", "--workers", "1", "--csv", str(csv)]
    assert main([*common, "--system", "straight"]) == 0
    assert main([*common, "--system", "expert-only"]) == 2
    err = capsys.readouterr().err
    assert "other settings" in err and "system.system" in err and "'straight'" in err
    assert main([*common, "--system", "straight"]) == 0  # the same settings resume (nothing left to fly)


def test_the_summary_is_strict_json():
    from monoavoid.system.evaluation import json_text

    text = json_text({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": None}})
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": {"d": None}}


def test_interrupting_a_command_exits_cleanly_saying_how_to_resume(monkeypatch, capsys):
    import monoavoid.system.evaluation as evaluation

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluation, "evaluate", interrupted)
    args = ["evaluate", "--system", "straight", "--depth", "true", "--episodes", "1"]
    assert main([*args, "--json", "out/x.json"]) == 130
    assert "rerun the same command to resume" in capsys.readouterr().err
    assert main(args) == 130  # nothing kept to resume from: it says so, and how to keep it next time
    assert "nothing was written (no --json or --csv)" in capsys.readouterr().err


def test_corrupt_state_files_are_named_with_the_way_out(tmp_path, capsys):
    csv = tmp_path / "rows.csv"
    common = ["evaluate", "--system", "straight", "--depth", "true", "--episodes", "1", "--workers", "1", "--csv",
              str(csv)]
    assert main(common) == 0
    (tmp_path / "rows.csv.settings.json").write_text('{"system": ')
    assert main(common) == 2
    assert "rows.csv.settings.json is not valid JSON" in capsys.readouterr().err
    policy = tmp_path / "policy.safetensors"
    policy.write_bytes((Path(__file__).parents[1] / "src/monoavoid/weights/policy.safetensors").read_bytes())
    policy.with_suffix(".json").write_text("{")
    from monoavoid.system.systems import SystemConfig, depth_weights_for

    with pytest.raises(ValueError, match=r"policy\.json is not valid JSON.*retrain the policy"):
        depth_weights_for(SystemConfig("rl", policy_weights=str(policy)))


def test_small_api_edges_give_clear_answers(tmp_path):
    from monoavoid.registry import list_weights
    from monoavoid.system.video import write_video

    write_video(np.zeros((3, 16, 16, 3), np.uint8), tmp_path / "a.gif")  # an array of frames, as a list is
    assert (tmp_path / "a.gif").stat().st_size > 0
    with pytest.raises(ValueError, match="unknown weights kind 'rainbow'"):
        list_weights("rainbow")
    assert list_weights("rainbow policy")
    out = subprocess.run([sys.executable, "-m", "monoavoid.system.pins"], capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "NAME [NAME ...]" in out.stderr  # no bare call re-pins every network


# ---------------------------------------------------------------------------------------------- the scheduler
def _build_fails(_: int) -> None:
    raise ValueError("no such weights")


def _build_dies(_: int) -> None:
    os._exit(7)


def _build_ok(marker: str) -> str:
    return marker


def _square_or_die_once(marker: str, task: int) -> int:
    if task == 3 and not os.path.exists(marker):
        Path(marker).write_text("died")
        os._exit(9)  # killed mid-task, once
    return task * task


@pytest.mark.slow
@pytest.mark.parametrize("build", [_build_fails, _build_dies])
def test_a_worker_that_cannot_start_is_fatal_not_restarted_forever(build):
    start = time.perf_counter()
    with pytest.raises(WorkerStartupError):
        run_tasks(build, (0,), _square_or_die_once, [1, 2, 3], 2, lambda *a: None)
    assert time.perf_counter() - start < 30


@pytest.mark.slow
def test_a_task_whose_worker_died_is_rerun_once_and_none_is_lost_or_duplicated(tmp_path):
    results: list[tuple[int, int | None, str | None]] = []
    marker = str(tmp_path / "died")
    run_tasks(_build_ok, (marker,), _square_or_die_once, list(range(6)), 2, lambda *r: results.append(r))
    assert sorted(task for task, _, _ in results) == list(range(6))
    assert all(value == task * task and error is None for task, value, error in results)
    assert Path(marker).exists()  # the worker did die once


@pytest.mark.slow
def test_growing_a_collision_collection_flies_the_missing_episodes(tmp_path):
    from monoavoid.safety.data import load_collision_data
    from monoavoid.system.collect_collision import CollectCollisionConfig, collect_collision

    def config(out: Path, episodes: int) -> CollectCollisionConfig:
        return CollectCollisionConfig(pilot="straight", depth="true", episodes=episodes, seed=40, out_dir=str(out),
                                      workers=2, episodes_per_shard=2)

    collect_collision(config(tmp_path / "grown", 3))
    assert collect_collision(config(tmp_path / "grown", 4))["episodes"] == 4
    collect_collision(config(tmp_path / "fresh", 4))
    grown, fresh = load_collision_data(tmp_path / "grown"), load_collision_data(tmp_path / "fresh")
    np.testing.assert_array_equal(grown.features, fresh.features)
    assert grown.outcomes == fresh.outcomes
    (tmp_path / "grown" / "shard_00000.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ValueError, match=r"shard_00000.npz is corrupt or truncated"):
        load_collision_data(tmp_path / "grown")
    assert collect_collision(config(tmp_path / "grown", 4))["episodes"] == 4  # a rerun re-collects it


def test_weights_holding_nan_are_refused_on_load(tmp_path):
    import torch

    from monoavoid.registry import load_weights
    from monoavoid.weights_io import WeightsError, save_tensors

    good = load_weights("policy_true_l20")
    tensors = {k: v.clone() for k, v in good.tensors.items()}
    first = next(k for k, v in tensors.items() if v.is_floating_point())
    tensors[first].view(-1)[0] = torch.nan
    path = save_tensors(tmp_path / "nan_policy.safetensors", tensors, good.sidecar)
    with pytest.raises(WeightsError, match=r"nan_policy.safetensors holds non-finite values"):
        load_weights(path)


@pytest.mark.slow
def test_collect_collision_with_bad_policy_weights_ends_fast(tmp_path):
    weights = tmp_path / "policy.safetensors"
    weights.write_bytes(b"")
    code, err, wall = _cli("collect-collision", "--episodes", "2", "--depth", "true", "--out", str(tmp_path / "data"),
                           "--policy-weights", str(weights))
    assert code == 2 and str(weights) in err and "Traceback" not in err and wall < 30, (code, err, wall)


def test_the_hybrid_hovers_when_its_kinematics_are_not_finite():
    import monoavoid as m

    env, pilot = m.make_system("hybrid-expert", depth="true")
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(5):
            obs, *_ = env.step(pilot.act(obs))
        bad = {**obs, "kinematics": np.full(16, np.nan, np.float32)}
        action = pilot.act(bad)  # the predictor's NaN counts as danger; the contingency hovers
        assert pilot.controller == "contingency" and np.array_equal(action, np.zeros(3, np.float32))
        env.step(action)  # and the env flies it
    finally:
        env.close()


@pytest.mark.slow
def test_growing_a_depth_collection_gives_the_data_of_a_fresh_one(tmp_path):
    from monoavoid.perception.collection import CollectConfig, collect_depth, load_depth_dataset

    def config(out: Path, frames: int) -> CollectConfig:
        return CollectConfig(frames=frames, seed=70, out_dir=str(out), shard_courses=2)

    collect_depth(config(tmp_path / "grown", 60))  # stops part-way through a course
    collect_depth(config(tmp_path / "grown", 150))
    collect_depth(config(tmp_path / "fresh", 150))
    grown, fresh = load_depth_dataset(tmp_path / "grown"), load_depth_dataset(tmp_path / "fresh")
    assert len(grown) == len(fresh) == 150
    np.testing.assert_array_equal(grown.course_seed, fresh.course_seed)
    np.testing.assert_array_equal(grown.steps, fresh.steps)
    np.testing.assert_array_equal(grown.images, fresh.images)
    (tmp_path / "grown" / "shard_00000.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ValueError, match=r"shard_00000.npz is corrupt or truncated"):
        load_depth_dataset(tmp_path / "grown")


def test_a_nan_depth_estimate_makes_the_hybrid_stop_not_fly_on():
    import monoavoid as m
    from monoavoid.sim.actions import action_to_velocity

    env, pilot = m.make_system("hybrid-expert", depth="true")
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(5):
            obs, *_ = env.step(pilot.act(obs))
        forward_mps = []
        for _ in range(40):  # past the expert's stop phase: read as free space, NaN made it fly on at 2.5 m/s
            blind = {**obs, "depth": np.full((9, 16), np.nan, np.float32)}  # the depth this system reads
            action = pilot.act(blind)
            assert pilot.controller == "contingency"
            forward_mps.append(float(action_to_velocity(action)[0]))
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        assert max(forward_mps) <= 0.05, forward_mps
    finally:
        env.close()


def test_non_finite_pinned_cars_are_refused_at_reset():
    from monoavoid.sim.env import StreetCourseEnv

    env = StreetCourseEnv()
    try:
        with pytest.raises(ValueError, match=r"reset option car_lateral_m must hold finite numbers"):
            env.reset(seed=0, options={"car_lateral_m": [0, 1, float("nan"), 0, 0, 0]})
        with pytest.raises(ValueError, match=r"reset option car_yaw_deg must hold finite numbers"):
            env.reset(seed=0, options={"car_yaw_deg": [0, 0, 0, 0, 0, float("inf")]})
    finally:
        env.close()


def test_a_sidecar_not_written_with_its_tensors_is_named(tmp_path, caplog):
    import json
    import logging

    import torch

    from monoavoid.weights_io import PAIR_KEY, load_tensors, save_tensors

    path = save_tensors(tmp_path / "w.safetensors", {"x": torch.zeros(2)}, {"step": 1})
    caplog.set_level(logging.WARNING)
    assert load_tensors(path, "make it")[1]["step"] == 1 and not caplog.records
    first = json.loads(path.with_suffix(".json").read_text())
    save_tensors(path, {"x": torch.ones(2)}, {"step": 2})
    path.with_suffix(".json").write_text(json.dumps(first))  # as if killed between the two writes
    _, sidecar = load_tensors(path, "make it")
    assert sidecar[PAIR_KEY] == first[PAIR_KEY] and "not written together" in caplog.text


@pytest.mark.parametrize("argv, message", [
    (["evaluate", "--system", "rl", "--threshold", "0.3"], "--threshold is for the systems that hand over"),
    (["evaluate", "--system", "hybrid-astar", "--expert", "paper"], "--expert is for hybrid-expert"),
    (["evaluate", "--system", "expert-only", "--policy-weights", "x"], "--policy-weights is for the systems"),
    (["evaluate", "--system", "rl", "--depth", "true", "--depth-weights", "depth_mix"], "nothing reads it"),
    (["evaluate-suite", "--system", "rl", "--course", "dense"], "pass --courses"),
    (["collect-collision", "--pilot", "straight", "--system", "hybrid-expert"], "leave --pilot out"),
    (["collect-depth", "--workers", "0"], "--workers must be >= 1"),
    (["train-policy", "--eval-every", "0"], "eval_every must be >= 1"),
    (["eval-collision", "--threshold", "2"], "--threshold must lie in"),
    (["suite-table", "/nonexistent:rl"], "no rl_\\*.csv in /nonexistent"),
    (["export-policy", "--snapshot", "x", "--eval-json", "/nonexistent.json"], "--eval-json /nonexistent.json"),
])
def test_flags_that_change_nothing_or_cannot_work_are_refused_before_any_work(argv, message, tmp_path, capsys):
    from monoavoid.cli import main

    assert main([*argv, *(["--out", str(tmp_path / "out")] if argv[0] in ("collect-depth", "train-policy") else [])]) == 2
    assert re.search(message, capsys.readouterr().err)


def test_the_python_api_warns_of_settings_its_system_ignores(caplog):
    import logging

    import monoavoid as m
    from monoavoid.system.systems import SystemConfig, ignored_settings

    assert ignored_settings(SystemConfig("hybrid-expert", threshold=0.3)) == []
    caplog.set_level(logging.WARNING)
    env, _ = m.make_system("straight", depth="true", threshold=0.3, policy_weights="no_such_file")
    env.close()
    warned = " ".join(r.getMessage() for r in caplog.records)
    assert "--threshold is for the systems that hand over" in warned and "--policy-weights is for" in warned


def test_a_resume_compares_only_the_settings_the_system_reads_and_old_records_as_their_day_flew(tmp_path):
    """The expert default moved (improved -> remembering): an rl or hybrid-astar CSV that recorded the old
    default resumes (neither flies an expert), a hybrid-expert one is refused, and one that recorded no expert
    at all is read as the improved expert that flew it."""
    from monoavoid.system.evaluation import EvaluateConfig, _check_settings
    from monoavoid.system.systems import SystemConfig

    for system, refused in (("rl", False), ("hybrid-astar", False), ("hybrid-expert", True)):
        csv = tmp_path / f"{system}.csv"
        config = EvaluateConfig(system=SystemConfig(system=system, depth="true"), episodes=1)
        _check_settings(csv, config, resuming=False)
        settings = csv.with_name(csv.name + ".settings.json")
        for edit in ("improved", None):
            saved = json.loads(settings.read_text())
            if edit is None:
                saved["system"].pop("expert")
            else:
                saved["system"]["expert"] = edit
            settings.write_text(json.dumps(saved))
            if refused:
                with pytest.raises(ValueError, match=r"system\.expert"):
                    _check_settings(csv, config, resuming=True)
            else:
                _check_settings(csv, config, resuming=True)


def test_a_pilot_alone_collection_resumes_whatever_expert_default_it_recorded(tmp_path):
    from monoavoid.system.collect_collision import MANIFEST, CollectCollisionConfig, _check_manifest

    config = CollectCollisionConfig(pilot="straight", depth="true", out_dir=str(tmp_path))
    _check_manifest(tmp_path, config)
    manifest = json.loads((tmp_path / MANIFEST).read_text())
    manifest["config"]["expert"] = "improved"  # the default of its day; the pilot alone flew no expert
    (tmp_path / MANIFEST).write_text(json.dumps(manifest))
    _check_manifest(tmp_path, config)
    (tmp_path / "h").mkdir()
    hybrid = CollectCollisionConfig(hybrid="hybrid-expert", depth="true", out_dir=str(tmp_path / "h"))
    _check_manifest(tmp_path / "h", hybrid)
    manifest = json.loads((tmp_path / "h" / MANIFEST).read_text())
    manifest["config"].pop("expert")  # recorded before the options were: the improved expert flew it
    (tmp_path / "h" / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="expert='improved'"):
        _check_manifest(tmp_path / "h", hybrid)


def test_eval_collision_scores_a_predictor_on_what_it_learned_to_warn_of(tmp_path):
    """collision_mix learned failures (collision or out of bounds), collision_rl collisions: eval-collision
    labels the episodes as each predictor was trained, unless --labels says otherwise, and records which."""
    from monoavoid.cli import _trained_on_labels
    from tests.synthetic import synthetic_collision_shards

    assert _trained_on_labels("collision_mix") == "failure"
    assert _trained_on_labels("collision_rl") == "collision"
    synthetic_collision_shards(tmp_path / "data")
    for extra, labels in (([], "collision"), (["--labels", "failure"], "failure")):
        out = tmp_path / f"{labels}.json"
        assert main(["eval-collision", "--data", str(tmp_path / "data"), "--weights", "collision_rl", "--batches",
                     "50", "--json", str(out), *extra]) == 0
        assert json.loads(out.read_text())["labels"] == labels


def test_a_setting_flagged_as_ignored_is_one_the_system_never_reads():
    """`ignored_settings` (the user's messages) and `unused_settings` (what a resume skips) hold the same
    knowledge: whatever the first flags for a system, the second lists as unread."""
    from monoavoid.system.systems import SYSTEMS, SystemConfig, ignored_settings, unused_settings

    changed = {"expert": "paper", "astar": "improved", "threshold": 0.3, "collision_weights": "x",
               "policy_weights": "x", "trigger_range_m": 5.0}
    for system in SYSTEMS:
        for trigger in ("learned", "corridor"):
            for name, value in changed.items():
                flagged = ignored_settings(SystemConfig(system, trigger=trigger, **{name: value}))
                if flagged:
                    assert name in unused_settings(system, trigger), (system, trigger, name, flagged)
                else:
                    assert name not in unused_settings(system, trigger) or system in ("rl", "straight", "dodge"), (
                        system, trigger, name)
