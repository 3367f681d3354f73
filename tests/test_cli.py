import json

import imageio.v3 as iio

from monoavoid.cli import main


def test_demo_writes_video_plot_and_summary(tmp_path, capsys):
    assert main(["demo", "--pilot", "straight", "--seed", "0", "--out", str(tmp_path), "--format", "gif"]) == 0
    printed = capsys.readouterr().out
    assert "outcome:" in printed
    summary = json.loads((tmp_path / "demo_straight_seed0.json").read_text())
    assert summary["outcome"] in ("collision", "completed")
    frames = iio.imread(tmp_path / "demo_straight_seed0.gif")
    assert frames.shape[0] == summary["steps"] + 1 and frames.shape[1:3] == (288, 1024)
    assert (tmp_path / "demo_straight_seed0_topdown.png").stat().st_size > 10_000


def test_benchmark_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["benchmark", "--json", str(out), "--steps", "5", "--resets", "12", "--all-cores"]) == 0
    figures = json.loads(out.read_text())["env"]
    assert figures["env_steps_per_s"] > 0 and figures["reset_ms_median"] > 0
    assert figures["rss_growth_mb"] is not None


