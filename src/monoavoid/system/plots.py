"""Top-down trajectory plots with the cars drawn (matplotlib, Agg backend, PNG)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from monoavoid.figures import pyplot, save_figure
from monoavoid.sim.config import CourseConfig

OUTCOME_COLOURS = {"completed": "tab:green", "collision": "tab:red", "out_of_bounds": "tab:orange",
                   "timeout": "tab:purple"}

CONTROLLER_COLOURS = {"nominal": "tab:cyan", "shield": "tab:green", "contingency": "tab:orange"}


def plot_controlled_episodes(episodes: Sequence[dict], course: CourseConfig, path: str | Path, title: str = "") -> Path:
    """Top-down plot, one panel per episode: nominal flight cyan, shield steps green, contingency segments orange,
    A* obstacle squares and planned paths (when the episode dict has "plans": [(squares world (k, 4, 2), path
    world (m, 2))])."""
    plt = pyplot()
    from matplotlib.patches import Polygon

    fig, axes = plt.subplots(len(episodes), 1, figsize=(11, 2.3 * len(episodes)), squeeze=False)
    for ax, episode in zip(axes[:, 0], episodes, strict=True):
        half = episode.get("track_half_width_m", course.track_half_width_m)  # the episode's, where it was drawn
        ax.axhspan(-course.road_half_width_m, course.road_half_width_m, color="0.9", zorder=0)
        for y in (-half, half):
            ax.axhline(y, color="0.3", lw=1, ls="--", zorder=1)
        ax.axvline(course.length_m, color="k", lw=1.5)
        for corners in episode["cars"]:
            ax.add_patch(Polygon(corners, closed=True, fc="tab:blue", ec="navy", alpha=0.5, zorder=2))
        xy = episode["xy"]
        controllers = episode["controllers"]
        for i in range(len(controllers)):
            colour = CONTROLLER_COLOURS.get(controllers[i], "tab:cyan")
            ax.plot(xy[i : i + 2, 0], xy[i : i + 2, 1], color=colour, lw=2.0, zorder=3, solid_capstyle="butt")
        for squares, planned in episode.get("plans", []):
            for square in squares:
                ax.add_patch(Polygon(square, closed=True, fc="none", ec="tab:red", lw=1.0, ls="-", zorder=4))
            if planned is not None and len(planned):
                ax.plot(planned[:, 0], planned[:, 1], color="tab:red", lw=1.0, ls=":", marker=".", ms=3, zorder=5)
        ax.plot(*xy[-1], marker="x" if episode["outcome"] == "collision" else "o",
                color=OUTCOME_COLOURS.get(episode["outcome"], "k"), ms=8, zorder=6)
        ax.set_xlim(-3, course.length_m + 3)
        ax.set_ylim(-course.road_half_width_m - 0.5, course.road_half_width_m + 0.5)
        ax.set_aspect("equal")
        ax.set_ylabel("y (m)")
        ax.set_title(f"course seed {episode['seed']}: {episode['outcome']} in {episode['steps']} steps, "
                     f"{episode['activations']} activations", fontsize=9)
    axes[-1, 0].set_xlabel("x down the street (m)   cyan: nominal pilot, green: shield, orange: contingency, "
                           "red: A* squares and paths")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)
