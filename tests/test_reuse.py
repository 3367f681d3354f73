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


def _settings(**system) -> dict:
    return resolved_settings(EvaluateConfig(system=SystemConfig(**{"depth": "true", **system}), seed=11))


def _source(tmp_path: Path, name: str = "source", **system) -> Path:
    """A CSV of three episodes, the second with a hand-over, and the settings file an evaluation writes."""
    path = tmp_path / f"{name}.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, FIELDS)
        writer.writeheader()
        for seed, activations in ((11, 0), (12, 2), (13, 0)):
            writer.writerow({k: "" for k in FIELDS} | {
                "seed": seed, "outcome": "completed", "steps": 340, "nominal_steps": 340, "contingency_steps": 0,
                "activations": activations, "final_x_m": 100.0, "collided_after_contingency": 0, "wall_s": 1.0})
    settings = {**_settings(**system), "git_revisions": ["test"]}
    path.with_name(path.name + ".settings.json").write_text(json.dumps(settings))
    return path


def test_a_hybrid_takes_the_episodes_another_contingency_never_flew(tmp_path):
    source = _source(tmp_path, system="hybrid-expert")
    rows = reusable_rows(source, _settings(system="hybrid-astar"), SEEDS)
    assert sorted(rows) == [11, 13]
    assert all(row["reused_from"] == str(source) for row in rows.values())
    assert sorted(reusable_rows(source, _settings(system="rl"), SEEDS)) == [11, 13]  # the pilot alone
    assert sorted(reusable_rows(source, _settings(system="hybrid-astar"), {13})) == [13]  # only the seeds asked


def test_the_same_evaluation_gives_every_row(tmp_path):
    source = _source(tmp_path, system="hybrid-expert")
    assert sorted(reusable_rows(source, _settings(system="hybrid-expert"), SEEDS)) == [11, 12, 13]
    other_expert = _settings(system="hybrid-expert", expert="paper")  # a contingency apart: no hand-over rows only
    assert sorted(reusable_rows(source, other_expert, SEEDS)) == [11, 13]


def test_a_lower_threshold_stands_for_a_higher_one_not_the_reverse(tmp_path):
    low = _source(tmp_path, "low", system="hybrid-expert", threshold=0.5)
    assert sorted(reusable_rows(low, _settings(system="hybrid-expert", threshold=0.8), SEEDS)) == [11, 13]
    high = _source(tmp_path, "high", system="hybrid-expert", threshold=0.8)
    with pytest.raises(ValueError, match=r"threshold 0.8 .above this one's 0.5"):
        reusable_rows(high, _settings(system="hybrid-expert", threshold=0.5), SEEDS)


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
        reusable_rows(source, _settings(**target), SEEDS)


def test_a_source_without_its_settings_is_refused(tmp_path):
    source = _source(tmp_path, system="hybrid-expert")
    source.with_name(source.name + ".settings.json").unlink()
    with pytest.raises(ValueError, match="so what flew its episodes is unknown"):
        reusable_rows(source, _settings(system="rl"), SEEDS)
    with pytest.raises(ValueError, match="no such file"):
        reusable_rows(tmp_path / "missing.csv", _settings(system="rl"), SEEDS)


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
    columns = ("outcome", "steps", "nominal_steps", "contingency_steps", "activations", "final_x_m", "collision_with")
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
