"""REPORT.md and the threshold-sweep plot from (synthetic) results, and the reproduce command's input checks."""

from __future__ import annotations

import pytest

from monoavoid.system.report import plot_threshold_sweep, write_report
from monoavoid.system.reproduce import ReproduceConfig


def _summary(completion, episodes=10):
    return {"episodes": episodes, "completion_rate": completion, "collision_rate": 1 - completion,
            "contingency_collision_rate": 0.5, "out_of_bounds_rate": 0.0, "timeout_rate": 0.0,
            "contingency_activation_rate": 0.6, "episode_length_mean": 400.0, "episode_length_se": 2.0,
            "wall_clock_s": 60.0, "workers": 2}


def test_report_puts_ours_beside_the_paper(tmp_path):
    collision = {"accuracy": 0.9, "precision": 0.8, "recall": 0.95, "f1": 0.87, "cross_entropy": 0.2, "tpr": 0.24,
                 "tnr": 0.7, "fpr": 0.05, "fnr": 0.01,
                 "natural": {"frames": 100, "positive_frames": 5, "precision": 0.3, "recall": 0.9, "f1": 0.45,
                             "auroc": 0.97, "average_precision": 0.6},
                 "alarms": {"false_alarms_per_episode": 0.4, "missed_collisions": 1, "collision_episodes": 5},
                 "data": {"episodes": 50}, "interval": {"f1_95": [0.81, 0.92]}}
    sweep = {"0.3": _summary(0.97), "0.5": _summary(0.95), "0.7": _summary(0.9)}
    results = {"machine": {"cpu": "test cpu", "cores": 2, "python": "3", "torch": "2", "mujoco": "4", "gl": "egl"},
               "git_revision": "abc", "config": {"retrain": False, "seed": 10000},
               "policy": {"20 estimated": _summary(0.8), "30 estimated": _summary(0.85), "40 estimated": _summary(0.9),
                          "20 true": _summary(0.95), "training": {}},
               "collision": {"rl": collision, "straight": collision},
               "systems": {s: _summary(0.9) for s in ("hybrid-astar", "hybrid-expert", "rl", "expert-only")},
               "sweep": sweep, "wall_clock_s": {"systems/rl": 120.0}}
    plot_threshold_sweep(sweep, tmp_path / "threshold_sweep.png")
    assert (tmp_path / "threshold_sweep.png").stat().st_size > 10_000
    text = write_report(results, tmp_path / "REPORT.md").read_text()
    assert "| 40 | estimated | 10 | 10.0 % | 0.0 % | 0.0 % | 90.0 % | 400.0 +- 2.0 | 59.7 % | 321.4 +- 3.6 |" in text
    assert "| f1 | 0.963 | 0.870 | 0.870 |" in text
    assert "| fresh episodes | - | 50 | 50 |" in text and "| f1, 95 % over episodes | - | 0.810-0.920 | 0.810-0.920 |" in text
    assert "94.9 %" in text and "threshold_sweep.png" in text and "test cpu" in text
    results["collision"]["rl_paper"] = {**collision, "f1": 0.5}  # the single-frame predictor gets its own column
    text = write_report(results, tmp_path / "REPORT.md").read_text()
    assert "single frame, 2000 episodes" in text and "| f1 | 0.963 | 0.870 | 0.500 | 0.870 |" in text
    assert "![rl_paper](collision_rl_paper.png)" in text


def test_reproduce_rejects_unknown_parts():
    with pytest.raises(ValueError, match="unknown parts"):
        ReproduceConfig(parts=("depth", "everything"))


def test_reproduce_flies_the_paper_course_networks_and_the_improved_expert(tmp_path, monkeypatch):
    """The reproduced tables were made with `policy`, `collision_rl` (or `collision_straight`), `depth` and the
    improved expert; the defaults moved to the course-family networks, and reproduce must not follow them."""
    from pathlib import Path

    from monoavoid.system import reproduce

    flown = []
    monkeypatch.setattr(reproduce, "evaluate", lambda config, json_path: flown.append(config.system) or {})
    weights = reproduce.shipped_weights()
    config = ReproduceConfig(out_dir=str(tmp_path))
    for system in ("rl", "hybrid-expert", "hybrid-astar", "expert-only"):
        reproduce._evaluate(config, weights, system, system, episodes=1)
    by_system = {c.system: c for c in flown}
    for system in ("rl", "hybrid-expert", "hybrid-astar"):
        assert Path(by_system[system].policy_weights).stem == "policy"
    for system in ("hybrid-expert", "hybrid-astar"):
        assert Path(by_system[system].collision_weights).stem == "collision_rl"
    assert Path(by_system["expert-only"].collision_weights).stem == "collision_straight"
    assert all(Path(c.depth_weights).stem == "depth" for c in flown)
    assert by_system["hybrid-expert"].expert == by_system["expert-only"].expert == "improved"


def test_reproduce_flies_hybrid_expert_first_and_each_threshold_reuses_what_was_flown(tmp_path, monkeypatch):
    """Table 6's rl and hybrid-astar take hybrid-expert's quiet courses; a sweep threshold takes the lower
    thresholds' and, from 0.5 up, Table 6's hybrid-expert row (flown at 0.5 on the same seeds)."""
    from pathlib import Path

    from monoavoid.system import report, reproduce

    flown = []

    def fake_evaluate(config, json_path):
        flown.append((config.system.system, config.system.threshold, [Path(p).name for p in config.reuse]))
        Path(config.csv_path).parent.mkdir(parents=True, exist_ok=True)
        Path(config.csv_path).write_text("seed\n")
        return {"episodes": config.episodes}

    monkeypatch.setattr(reproduce, "evaluate", fake_evaluate)
    monkeypatch.setattr(report, "plot_threshold_sweep", lambda sweep, path: path)
    monkeypatch.setattr(report, "write_report", lambda results, path: path)
    reproduce.reproduce(ReproduceConfig(out_dir=str(tmp_path), parts=("systems", "sweep"), episodes=2,
                                        other_episodes=1, sweep_episodes=1, sweep_thresholds=(0.7, 0.3, 0.5)),
                        progress=lambda _: None)
    table6, sweep = flown[:4], flown[4:]
    assert table6[0] == ("hybrid-expert", 0.5, [])
    assert {row[0]: row[2] for row in table6[1:]} == {"hybrid-astar": ["hybrid-expert.csv"],
                                                      "rl": ["hybrid-expert.csv"], "expert-only": []}
    assert sweep == [("hybrid-expert", 0.3, []),
                     ("hybrid-expert", 0.5, ["sweep_hybrid-expert_0.3.csv", "hybrid-expert.csv"]),
                     ("hybrid-expert", 0.7, ["sweep_hybrid-expert_0.3.csv", "sweep_hybrid-expert_0.5.csv",
                                             "hybrid-expert.csv"])]


def test_reproduce_flies_everything_when_a_reused_source_is_refused(tmp_path, monkeypatch):
    """An older run's CSV in the folder, flown otherwise, is refused by --reuse: reproduce says so and flies."""
    from monoavoid.system import reproduce

    calls = []

    def fake_evaluate(config, json_path):
        calls.append(config.reuse)
        if config.reuse:
            raise ValueError(f"--reuse {config.reuse[0]} was flown with another depth weights")
        return {"episodes": config.episodes}

    (tmp_path / "evaluations").mkdir()
    (tmp_path / "evaluations" / "hybrid-expert.csv").write_text("seed\n")
    monkeypatch.setattr(reproduce, "evaluate", fake_evaluate)
    config = ReproduceConfig(out_dir=str(tmp_path))
    summary = reproduce._evaluate(config, reproduce.shipped_weights(), "hybrid-astar", "hybrid-astar", 1,
                                  reuse=(str(tmp_path / "evaluations" / "hybrid-expert.csv"), str(tmp_path / "no.csv")))
    assert summary == {"episodes": 1}
    assert calls == [(str(tmp_path / "evaluations" / "hybrid-expert.csv"),), ()]  # a missing CSV is not offered
