"""`evaluate --reuse`: which episodes of another evaluation are this one's flights (system/reuse.py)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from monoavoid.system.evaluation import FIELDS, EvaluateConfig, evaluate, read_rows, resolved_settings
from monoavoid.system.reuse import reusable_rows
from monoavoid.system.systems import SystemConfig

SEEDS = {11, 12, 13}


def _rows(source, target, seeds) -> dict[int, dict]:
    return reusable_rows(source, target, seeds)[0]


def _settings(**system) -> dict:
    return resolved_settings(EvaluateConfig(system=SystemConfig(**{"depth": "true", **system}), seed=11))


def _source(tmp_path: Path, name: str = "source", handovers: tuple[int, ...] = (0, 2, 0), depth_mae: str = "",
            reused_from: str = "", **system) -> Path:
    """A CSV of episodes on seeds 11, 12, ... (the second with a hand-over, by default) and the settings file an
    evaluation writes."""
    path = tmp_path / f"{name}.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, FIELDS)
        writer.writeheader()
        for seed, activations in enumerate(handovers, start=11):
            writer.writerow({k: "" for k in FIELDS} | {
                "seed": seed, "outcome": "completed", "steps": 340, "nominal_steps": 340, "contingency_steps": 0,
                "activations": activations, "final_x_m": 100.0, "collided_after_contingency": 0, "wall_s": 1.0,
                "depth_mae_m": depth_mae, "reused_from": reused_from})
    settings = {**_settings(**system), "git_revisions": ["test"]}
    path.with_name(path.name + ".settings.json").write_text(json.dumps(settings))
    return path


def test_a_hybrid_takes_the_episodes_another_contingency_never_flew(tmp_path):
    source = _source(tmp_path, system="hybrid-expert")
    rows = _rows(source, _settings(system="hybrid-astar"), SEEDS)
    assert sorted(rows) == [11, 13]
    assert all(row["reused_from"] == str(source) for row in rows.values())
    assert sorted(_rows(source, _settings(system="rl"), SEEDS)) == [11, 13]  # the pilot alone
    assert sorted(_rows(source, _settings(system="hybrid-astar"), {13})) == [13]  # only the seeds asked


def test_the_same_evaluation_gives_every_row(tmp_path, monkeypatch):
    from monoavoid import weights_io

    monkeypatch.setattr(weights_io, "git_revision", lambda: "test")  # the revision that flew the source
    source = _source(tmp_path, system="hybrid-expert")
    assert sorted(_rows(source, _settings(system="hybrid-expert"), SEEDS)) == [11, 12, 13]
    other_expert = _settings(system="hybrid-expert", expert="paper")  # a contingency apart: no hand-over rows only
    assert sorted(_rows(source, other_expert, SEEDS)) == [11, 13]


def test_a_lower_threshold_stands_for_a_higher_one_not_the_reverse(tmp_path):
    low = _source(tmp_path, "low", system="hybrid-expert", threshold=0.5)
    assert sorted(_rows(low, _settings(system="hybrid-expert", threshold=0.8), SEEDS)) == [11, 13]
    high = _source(tmp_path, "high", system="hybrid-expert", threshold=0.8)
    with pytest.raises(ValueError, match=r"threshold 0.8 .above this one's 0.5"):
        _rows(high, _settings(system="hybrid-expert", threshold=0.5), SEEDS)


@pytest.mark.parametrize("source_system, target, match", [
    ("rl", {"system": "hybrid-expert"}, "flew rl alone, which does not say when"),
    ("hybrid-expert", {"system": "expert-only"}, r"nominal pilot is not expert-only's .straight."),
    ("hybrid-expert", {"system": "dodge"}, "dodge is neither a nominal pilot alone"),
    ("hybrid-expert", {"system": "rl", "course": "dense"}, "another course"),
    ("hybrid-expert", {"system": "hybrid-astar", "trigger": "corridor"}, "another trigger 'learned'"),
    ("hybrid-expert", {"system": "rl", "policy_weights": "policy_l30"}, "another policy weights"),
    ("hybrid-expert", {"system": "rl", "depth": "estimated"}, "another depth 'true'"),
])
def test_a_source_flown_otherwise_is_refused_naming_what_differs(tmp_path, source_system, target, match):
    source = _source(tmp_path, system=source_system)
    with pytest.raises(ValueError, match=match):
        _rows(source, _settings(**target), SEEDS)


def test_a_source_without_its_settings_is_refused(tmp_path):
    source = _source(tmp_path, system="hybrid-expert")
    source.with_name(source.name + ".settings.json").unlink()
    with pytest.raises(ValueError, match="so what flew its episodes is unknown"):
        _rows(source, _settings(system="rl"), SEEDS)
    with pytest.raises(ValueError, match="no such file"):
        _rows(tmp_path / "missing.csv", _settings(system="rl"), SEEDS)


@pytest.mark.slow
def test_reused_episodes_are_the_flights_flown_in_full(tmp_path):
    """The premise, flown: hybrid-astar and rl taking hybrid-expert's episodes without a hand-over give the rows
    they give flown in full, and fly the others (true depth on the paper's street, where some of these seeds hand over)."""
    def run(system: str, name: str, reuse: tuple[str, ...] = ()) -> dict:
        config = EvaluateConfig(system=SystemConfig(system=system, depth="true"), episodes=8,
                                seed=31_000_000, workers=1, csv_path=str(tmp_path / f"{name}.csv"), reuse=reuse)
        return evaluate(config)

    run("hybrid-expert", "source")
    source = read_rows(tmp_path / "source.csv")
    quiet = sorted(s for s, r in source.items() if r["activations"] == "0")
    assert 0 < len(quiet) < len(source), "the seeds must include episodes with and without a hand-over"
    columns = ("outcome", "steps", "nominal_steps", "contingency_steps", "activations", "final_x_m", "collision_with",
               "collided_after_contingency", "handback_alarms", "releases", "depth_mae_m")
    for system in ("hybrid-astar", "rl"):
        summary = run(system, f"{system}_reused", (str(tmp_path / "source.csv"),))
        assert summary["reused_episodes"] == len(quiet)
        run(system, f"{system}_flown")
        reused, flown = read_rows(tmp_path / f"{system}_reused.csv"), read_rows(tmp_path / f"{system}_flown.csv")
        assert sorted(s for s, r in reused.items() if r["reused_from"]) == quiet
        for seed in flown:
            assert [reused[seed][c] for c in columns] == [flown[seed][c] for c in columns], (system, seed)


def test_the_suite_reuses_each_course_from_the_system_named():
    from monoavoid.system.suite import SuiteConfig, _reuse_paths

    config = SuiteConfig(system=SystemConfig(system="rl"), out_dir="out/s", reuse=("hybrid-expert", "o/x:hybrid-astar"))
    assert _reuse_paths(config, "fog") == [Path("out/s/hybrid-expert_fog.csv"), Path("o/x/hybrid-astar_fog.csv")]


def test_an_evaluation_takes_the_rows_and_keeps_them_and_who_flew_them(tmp_path):
    source = _source(tmp_path, handovers=(0, 0), system="hybrid-expert")
    target = tmp_path / "rl.csv"
    config = EvaluateConfig(system=SystemConfig(system="rl", depth="true"), episodes=2, seed=11, workers=1,
                            csv_path=str(target), reuse=(str(source),))
    summary = evaluate(config)  # nothing left to fly
    assert summary["reused_episodes"] == 2 and summary["reused_from"] == [str(source)]
    rows = read_rows(target)
    assert sorted(rows) == [11, 12] and {r["reused_from"] for r in rows.values()} == {str(source)}
    assert {r["handback_alarms"] for r in rows.values()} == {"0"}  # an older source's empty column, filled
    settings = json.loads(target.with_name("rl.csv.settings.json").read_text())
    assert "test" in settings["git_revisions"]  # the revision that flew the reused rows is kept
    again = evaluate(EvaluateConfig(system=config.system, episodes=2, seed=11, workers=1, csv_path=str(target)))
    assert again["reused_episodes"] == 2  # a resume without --reuse keeps them, flying nothing


def test_a_chain_of_reuses_names_the_csv_that_flew_each_row(tmp_path):
    source = _source(tmp_path, reused_from="first.csv", system="hybrid-expert")
    assert {r["reused_from"] for r in _rows(source, _settings(system="rl"), SEEDS).values()} == {"first.csv"}


def test_rows_without_the_depth_error_are_refused_on_estimated_depth(tmp_path):
    """Only the flown rows would carry it: the mean would describe the episodes that handed over."""
    estimated = {"system": "hybrid-expert", "depth": "estimated"}
    with pytest.raises(ValueError, match="before the depth CNN's error was recorded"):
        _rows(_source(tmp_path, **estimated), _settings(**{**estimated, "system": "rl"}), SEEDS)
    fine = _source(tmp_path, "fine", depth_mae="0.31", **estimated)
    assert sorted(_rows(fine, _settings(**{**estimated, "system": "rl"}), SEEDS)) == [11, 13]


def test_settings_without_weights_digests_are_refused_saying_so(tmp_path):
    source = _source(tmp_path, system="hybrid-expert")
    settings_path = source.with_name(source.name + ".settings.json")
    settings = json.loads(settings_path.read_text())
    del settings["weights_sha256"]
    settings_path.write_text(json.dumps(settings))
    with pytest.raises(ValueError, match="its settings predate weights digests"):
        _rows(source, _settings(system="rl"), SEEDS)


def test_the_corridor_trigger_compares_its_range_and_threshold(tmp_path):
    corridor = {"system": "hybrid-expert", "trigger": "corridor"}
    source = _source(tmp_path, **corridor, threshold=1.0)  # p <= 1.0 always: it never hands over
    with pytest.raises(ValueError, match=r"threshold 1\.0"):
        _rows(source, _settings(**corridor), SEEDS)
    ranged = _source(tmp_path, "ranged", **corridor, trigger_range_m=6.0)
    with pytest.raises(ValueError, match=r"trigger range 6\.0 m"):
        _rows(ranged, _settings(**{**corridor, "system": "hybrid-astar"}), SEEDS)


def test_the_suite_refuses_a_reuse_that_names_no_system():
    from monoavoid.system.suite import SuiteConfig

    with pytest.raises(ValueError, match="--reuse hybrid_expert: name a system's suite output"):
        SuiteConfig(system=SystemConfig(system="rl"), reuse=("hybrid_expert",))


@pytest.mark.parametrize("here", ["other", "test-dirty", "unknown"])
def test_hand_over_rows_need_the_same_code_not_only_the_same_settings(tmp_path, monkeypatch, here):
    """A contingency's code is not a setting: flown by another (or an unknown, or a dirty) revision, the same
    settings give only the episodes without a hand-over."""
    from monoavoid import weights_io

    monkeypatch.setattr(weights_io, "git_revision", lambda: here)
    source = _source(tmp_path, system="hybrid-expert")  # flown by revision "test"
    assert sorted(_rows(source, _settings(system="hybrid-expert"), SEEDS)) == [11, 13]


def test_a_snapshot_without_git_declares_its_revision(tmp_path, monkeypatch):
    """A `git archive` tree has no .git: MONOAVOID_GIT_REVISION names its commit in every settings file, and a
    source flown by that same declared revision gives its hand-over rows too."""
    from monoavoid import weights_io
    from monoavoid.weights_io import git_revision

    monkeypatch.setenv("MONOAVOID_GIT_REVISION", "test")
    monkeypatch.setattr(weights_io, "_git_revision", lambda: "abc1234")
    assert git_revision() == "abc1234"  # a checkout git can read keeps its own revision
    monkeypatch.setattr(weights_io, "_git_revision", lambda: "unknown")  # the snapshot: no .git
    assert git_revision() == "test"
    source = _source(tmp_path, system="hybrid-expert")  # flown by revision "test"
    assert sorted(_rows(source, _settings(system="hybrid-expert"), SEEDS)) == [11, 12, 13]


def test_a_row_the_shield_flew_in_is_not_the_pilot_s_flight(tmp_path):
    """A shield step changes the flight without a hand-over: such rows are not taken, by a target with or
    without a shield; a source without one, where nothing handed over, never alarmed, so a shield target takes it."""
    plain = _source(tmp_path, "plain", system="hybrid-expert", shield="off")
    assert sorted(_rows(plain, _settings(system="hybrid-expert", shield="first"), SEEDS)) == [11, 13]
    shielded = _source(tmp_path, "shielded", handovers=(0, 0, 0), system="hybrid-expert", shield="first")
    with open(shielded) as handle:
        rows = list(csv.DictReader(handle))
    rows[0]["shield_steps"] = "3"  # seed 11: the shield flew three steps, nothing handed over
    with open(shielded, "w", newline="") as handle:
        writer = csv.DictWriter(handle, FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    for target in (_settings(system="hybrid-expert"), _settings(system="rl"),
                   _settings(system="hybrid-expert", shield="only")):
        assert sorted(_rows(shielded, target, SEEDS)) == [12, 13]


def test_rows_flown_in_another_depth_precision_are_taken_and_said_so(tmp_path, caplog):
    """A source flown on a CPU of another kind (bf16 against fp32, or fp32 of another instruction set) is the
    same system but not the same flights: its rows are taken, the warning says so, and the target's settings list
    both precisions."""
    from monoavoid.perception.estimator import depth_precision

    source = _source(tmp_path, handovers=(0, 0), depth_mae="0.3", system="hybrid-expert", depth="estimated")
    settings_path = source.with_name(source.name + ".settings.json")
    settings = json.loads(settings_path.read_text())
    settings_path.write_text(json.dumps({**settings, "depth_precisions": ["fp32-ELSEWHERE"]}))
    assert reusable_rows(source, _settings(system="rl", depth="estimated"), SEEDS)[2] == ["fp32-ELSEWHERE"]
    target = tmp_path / "rl.csv"
    config = EvaluateConfig(system=SystemConfig(system="rl"), episodes=2, seed=11, workers=1, csv_path=str(target),
                            reuse=(str(source),))
    with caplog.at_level("WARNING"):
        assert evaluate(config)["reused_episodes"] == 2
    assert f"depth CNN ran in fp32-ELSEWHERE with {depth_precision()} here" in caplog.text
    written = json.loads(target.with_name("rl.csv.settings.json").read_text())
    assert written["depth_precisions"] == [depth_precision(), "fp32-ELSEWHERE"]


def test_merged_keeps_order_and_adds_only_what_is_missing():
    from monoavoid.system.evaluation import merged

    assert merged(["a", "b"], ["b", "c", "c", "a", "d"]) == ["a", "b", "c", "d"]
    assert merged([], ["x"]) == ["x"]
    kept = ["a"]
    assert merged(kept, ["b"]) == ["a", "b"] and kept == ["a"]  # the kept list is not changed in place
