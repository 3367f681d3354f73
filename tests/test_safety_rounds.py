"""`monoavoid train-safety`: round 0 validated, round k collected with the last predictor, trained, validated
in closed loop, and the round chosen by the written rule; a rerun resumes."""

from __future__ import annotations

import json

import pytest

from monoavoid.cli import main
from monoavoid.system.safety_rounds import choose
from tests.synthetic import synthetic_collision_shards


def test_the_choice_is_by_closed_loop_completion_then_collision_then_the_earlier_round():
    def r(completion, collision):
        return {"validation": {"completion_rate": completion, "collision_rate": collision}}

    assert choose([r(0.90, 0.02), r(0.95, 0.03), r(0.95, 0.01)]) == 2
    assert choose([r(0.95, 0.01), r(0.95, 0.01)]) == 0


@pytest.mark.slow
def test_one_round_of_the_safety_layer_collects_trains_validates_and_resumes(tmp_path):
    synthetic_collision_shards(tmp_path / "open_loop")
    argv = ["train-safety", "--system", "expert-only", "--depth", "true", "--rounds", "1", "--episodes", "2",
            "--val-episodes", "2", "--batches", "40", "--open-loop-data", str(tmp_path / "open_loop"),
            "--out", str(tmp_path / "safety"), "--workers", "1", "--label-every", "2", "--history", "10",
            "--select-by", "average_precision"]
    assert main(argv) == 0
    report = json.loads((tmp_path / "safety" / "rounds.json").read_text())
    assert report["config"]["label_every"] == 2 and report["config"]["history"] == [10]
    manifest = json.loads((tmp_path / "safety" / "data_round1" / "manifest.json").read_text())
    assert manifest["config"]["label_every"] == 2  # the collection was thinned as asked
    from monoavoid.weights_io import load_tensors

    _, sidecar = load_tensors(tmp_path / "safety" / "train_round1" / "best.safetensors", "test")
    assert sidecar["history"] == [10]  # the predictor was trained with the history asked for
    assert sidecar["config"]["select_by"] == "average_precision"  # and its checkpoint kept by the figure asked for
    assert [r["round"] for r in report["rounds"]] == [0, 1] and report["chosen_round"] in (0, 1)
    assert report["rounds"][1]["data"][-1].endswith("data_round1")
    assert report["rounds"][1]["collected"]["episodes"] == 2
    for entry in report["rounds"]:
        assert 0 <= entry["validation"]["completion_rate"] <= 1
    assert main(argv) == 0  # everything on disk: a rerun resumes each step and ends with the same figures
    again = json.loads((tmp_path / "safety" / "rounds.json").read_text())
    assert [r["validation"] for r in again["rounds"]] == [r["validation"] for r in report["rounds"]]


def test_the_safety_layer_flies_the_hybrid_it_will_guard(tmp_path):
    from monoavoid.system.collect_collision import CollectCollisionConfig, _check_manifest
    from monoavoid.system.safety_rounds import SafetyRoundsConfig, _hybrid

    rounds = SafetyRoundsConfig(system="hybrid-astar", astar_backups=3, threshold=0.4, handback_cap=2)
    flown = _hybrid(rounds, "w.safetensors")
    assert (flown.astar_backups, flown.threshold, flown.handback_cap, flown.collision_weights) == (
        3, 0.4, 2, "w.safetensors")
    collect = CollectCollisionConfig(hybrid="hybrid-astar", astar_backups=3, out_dir=str(tmp_path))
    assert collect.system.astar_backups == 3
    _check_manifest(tmp_path, collect)
    with pytest.raises(ValueError, match="astar_backups"):  # rows of another hybrid are not mixed in
        _check_manifest(tmp_path, CollectCollisionConfig(hybrid="hybrid-astar", out_dir=str(tmp_path)))
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    for name in ("expert", "astar", "astar_backups", "threshold", "handback_cap"):
        del manifest["config"][name]  # a folder from before the options were kept: the hybrid at its defaults
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    _check_manifest(tmp_path, CollectCollisionConfig(hybrid="hybrid-astar", out_dir=str(tmp_path)))
    with pytest.raises(ValueError, match="need --system"):
        CollectCollisionConfig(pilot="rl", threshold=0.3)
    with pytest.raises(ValueError, match="A\\* systems"):
        SafetyRoundsConfig(system="hybrid-expert", astar_backups=1)


def test_the_hybrid_options_default_as_the_system_does():
    from monoavoid.system.systems import HybridOptions, SystemConfig

    system = SystemConfig()
    assert HybridOptions().hybrid_options() == {name: getattr(system, name) for name in HybridOptions().hybrid_options()}


def test_the_rounds_fly_the_nominal_pilot_asked_for(tmp_path):
    """A predictor is for the pilot it was trained beside: the rounds' flights and validations fly the policy
    given, and a folder collected beside another pilot is not resumed with this one."""
    from monoavoid.registry import weights_path
    from monoavoid.system.collect_collision import CollectCollisionConfig, _check_manifest
    from monoavoid.system.safety_rounds import SafetyRoundsConfig, _hybrid

    rounds = SafetyRoundsConfig(system="hybrid-expert", policy_weights="policy_l20")
    assert _hybrid(rounds, "w.safetensors").policy_weights == "policy_l20"
    _check_manifest(tmp_path, CollectCollisionConfig(hybrid="hybrid-expert", policy_weights="policy_l20",
                                                     out_dir=str(tmp_path)))
    with pytest.raises(ValueError, match="policy_weights"):
        _check_manifest(tmp_path, CollectCollisionConfig(hybrid="hybrid-expert", out_dir=str(tmp_path)))
    assert weights_path("policy_l20").exists()
    with pytest.raises(ValueError, match="flies none"):
        SafetyRoundsConfig(system="expert-only", policy_weights="policy_l20")


def test_the_rounds_see_through_the_depth_cnn_asked_for():
    """expert-only's rounds fly its default CNN (`depth_mix`) unless --depth-weights names another, and the
    command line passes it through."""
    from monoavoid.cli import build_parser
    from monoavoid.system.safety_rounds import SafetyRoundsConfig, _hybrid
    from monoavoid.system.systems import depth_weights_for

    assert depth_weights_for(_hybrid(SafetyRoundsConfig(system="expert-only"))) == "depth_mix"
    assert depth_weights_for(_hybrid(SafetyRoundsConfig(system="expert-only", depth_weights="depth"))) == "depth"
    args = build_parser().parse_args(["train-safety", "--system", "expert-only", "--depth-weights", "depth"])
    assert args.depth_weights == "depth"
    with pytest.raises(ValueError, match="nothing reads it"):
        SafetyRoundsConfig(system="expert-only", depth="true", depth_weights="depth")


def test_the_rounds_validate_and_collect_through_the_depth_cnn_asked_for(tmp_path, monkeypatch):
    from monoavoid.cli import main
    from monoavoid.system import safety_rounds
    from monoavoid.system.systems import depth_weights_for

    flown = []

    class Stop(Exception):
        pass

    def validate(config, path):
        flown.append(depth_weights_for(config.system))
        return {"completion_rate": 1.0, "collision_rate": 0.0, "out_of_bounds_rate": 0.0, "timeout_rate": 0.0,
                "completion_rate_se": 0.0, "episode_length_mean": 1.0}

    def collect(config, *args, **kwargs):
        flown.append(depth_weights_for(config.system))
        raise Stop  # before anything is flown

    monkeypatch.setattr(safety_rounds, "evaluate", validate)
    monkeypatch.setattr(safety_rounds, "collect_collision", collect)
    with pytest.raises(Stop):
        main(["train-safety", "--system", "expert-only", "--depth-weights", "depth", "--rounds", "1",
              "--open-loop-data", str(tmp_path / "none"), "--out", str(tmp_path / "run")])
    assert flown == ["depth", "depth"]  # round 0's validation, then round 1's collection


def test_the_default_predictor_is_the_one_trained_beside_the_pilot_and_the_hybrid(tmp_path):
    """A policy's sidecar names the predictors trained beside it, per hybrid or for the pilot alone; a policy
    that names none gets the shipped `collision_rl`, and an explicit predictor always wins."""
    import shutil

    from monoavoid.registry import DEFAULT_PREDICTOR, GUARDED_BY, default_predictor, weights_path
    from monoavoid.system.systems import SystemConfig, predictor_for
    from monoavoid.weights_io import WeightsError

    policy = tmp_path / "pilot.safetensors"
    shutil.copy(weights_path("policy_l20"), policy)
    sidecar = json.loads(weights_path("policy_l20").with_suffix(".json").read_text())
    sidecar.pop(GUARDED_BY, None)
    policy.with_suffix(".json").write_text(json.dumps(sidecar))
    assert default_predictor("rl", "hybrid-expert", policy) == DEFAULT_PREDICTOR["rl"]
    sidecar[GUARDED_BY] = {"hybrid-expert": "collision_he", "rl": "collision_alone"}
    policy.with_suffix(".json").write_text(json.dumps(sidecar))
    assert predictor_for(SystemConfig(system="hybrid-expert", policy_weights=str(policy))) == "collision_he"
    assert predictor_for(SystemConfig(system="hybrid-astar", policy_weights=str(policy))) == "collision_alone"
    assert default_predictor("straight", "expert-only") == DEFAULT_PREDICTOR["straight"]
    sidecar[GUARDED_BY] = {"hybrid-expert": "beside.safetensors"}  # a file next to the policy, from anywhere
    policy.with_suffix(".json").write_text(json.dumps(sidecar))
    assert predictor_for(SystemConfig(system="hybrid-expert", policy_weights=str(policy))) == str(
        tmp_path / "beside.safetensors")
    assert default_predictor("rl", "hybrid-astar", policy) == DEFAULT_PREDICTOR["rl"]  # none named: warned
    sidecar[GUARDED_BY] = ["collision_he"]
    policy.with_suffix(".json").write_text(json.dumps(sidecar))
    with pytest.raises(WeightsError, match="guarded_by"):
        default_predictor("rl", "hybrid-expert", policy)


def test_rounds_reading_the_track_edges_refuse_open_loop_data_without_widths_before_flying(tmp_path):
    from monoavoid.system.safety_rounds import SafetyRoundsConfig, train_safety

    synthetic_collision_shards(tmp_path / "open_loop")  # no track_half_width: collected before it was kept
    config = SafetyRoundsConfig(system="expert-only", depth="true", inputs="track",
                                open_loop_data=(str(tmp_path / "open_loop"),), out_dir=str(tmp_path / "safety"))
    with pytest.raises(ValueError, match="backfill_track_width"):
        train_safety(config)
    assert not (tmp_path / "safety").exists()  # nothing flown, nothing written


def test_a_predictor_with_a_folded_threshold_warns_when_flown_at_another(caplog):
    from monoavoid.system.systems import SystemConfig, make_system

    for threshold in (0.5, 0.95):
        with caplog.at_level("WARNING"):
            env, _ = make_system(SystemConfig(system="hybrid-expert", depth="true", collision_weights="collision_mix",
                                              threshold=threshold))
        env.close()
        if threshold == 0.5:
            assert "folded" not in caplog.text  # at the default threshold: as chosen
    assert "threshold 0.95 folded in" in caplog.text


def test_round_zero_data_of_another_pilot_is_refused_naming_the_folder(tmp_path):
    """Round 0's data must be flights of the pilot the rounds guard: the paper-course policy's folder beside
    policy_mix's rounds (the default since 2026-12-18) is refused before any flight."""
    from monoavoid.registry import weights_path
    from monoavoid.system.safety_rounds import SafetyRoundsConfig, check_open_loop_pilot
    from monoavoid.weights_io import file_digest

    def folder(name, pilot, policy):
        (tmp_path / name).mkdir()
        digest = {"policy": file_digest(weights_path(policy))} if policy else {}
        (tmp_path / name / "manifest.json").write_text(json.dumps({"config": {"pilot": pilot, "policy_weights": policy},
                                                                   "weights_sha256": digest}))
        return str(tmp_path / name)

    mine, other, straight = folder("mine", "rl", "policy_mix"), folder("other", "rl", "policy"), folder(
        "straight", "straight", None)
    check_open_loop_pilot(SafetyRoundsConfig(open_loop_data=(mine,)))
    check_open_loop_pilot(SafetyRoundsConfig(open_loop_data=(other,), policy_weights="policy"))
    with pytest.raises(ValueError, match=r"other.*another RL pilot"):
        check_open_loop_pilot(SafetyRoundsConfig(open_loop_data=(mine, other)))
    with pytest.raises(ValueError, match="straight pilot's flights"):
        check_open_loop_pilot(SafetyRoundsConfig(open_loop_data=(straight,)))
    check_open_loop_pilot(SafetyRoundsConfig(system="expert-only", open_loop_data=(straight,)))
