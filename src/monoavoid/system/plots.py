"""Top-down trajectory plots with the cars drawn (matplotlib, Agg backend, PNG)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from monoavoid.sim.config import CourseConfig
from monoavoid.system.episode import EpisodeRecord

OUTCOME_COLOURS = {"completed": "tab:green", "collision": "tab:red", "out_of_bounds": "tab:orange", "timeout": "tab:purple"}


def plot_top_down(records: Sequence[EpisodeRecord], course: CourseConfig, path: str | Path, title: str = "") -> Path:
    """Write a top-down plot of one or more episodes (cars of the first episode drawn) to `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    fig, ax = plt.subplots(figsize=(11, 3.4))
    half = course.track_half_width_m
    ax.axhspan(-course.road_half_width_m, course.road_half_width_m, color="0.85", zorder=0)
    for y in (-half, half):
        ax.axhline(y, color="0.3", lw=1, ls="--", zorder=1)
    ax.axvline(0, color="0.5", lw=0.8)
    ax.axvline(course.length_m, color="k", lw=1.5)
    if records:
        for i, corners in enumerate(records[0].car_footprints):
            ax.add_patch(Polygon(corners, closed=True, fc="tab:blue", ec="navy", alpha=0.55, zorder=2,
                                 label="car" if i == 0 else None))
    seen: set[str] = set()
    for record in records:
        colour = OUTCOME_COLOURS.get(record.outcome, "k")
        label = record.outcome if record.outcome not in seen else None
        seen.add(record.outcome)
        ax.plot(record.xy_m[:, 0], record.xy_m[:, 1], color=colour, lw=1.6, zorder=3, label=label)
        ax.plot(*record.xy_m[-1], marker="x" if record.outcome == "collision" else "o", color=colour, zorder=4)
    ax.set_xlim(-3, course.length_m + 3)
    ax.set_ylim(-course.road_half_width_m - 0.5, course.road_half_width_m + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x down the street (m)")
    ax.set_ylabel("y, left + (m)")
    ax.set_title(title or "top-down trajectory")
    ax.legend(loc="upper left", fontsize=8, ncol=5, bbox_to_anchor=(0, -0.25))
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp" + path.suffix)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
