"""The learning curve: greedy completion (and collision) on the held-out seeds against env steps, per stage."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

from monoavoid.figures import pyplot, save_figure


def plot_learning_curve(runs: dict[str, list[dict]], path: str | Path, validation: list[dict] | None = None) -> Path:
    """`runs`: label -> training evaluations (dicts with env_steps, completion_rate, collision_rate, penalty);
    `validation`: select-policy candidates (weights path, completion_mean), drawn as stars at their env steps
    (filled: the raw network, hollow: its averaged twin)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9.5, 4))
    for (label, evaluations), colour in zip(runs.items(), ["tab:blue", "tab:orange", "tab:green", "tab:red"],
                                            strict=False):
        steps = [e["env_steps"] / 1000 for e in evaluations]
        ax.plot(steps, [e["completion_rate"] for e in evaluations], "o-", color=colour, ms=3,
                label=f"{label}: completion")
        ax.plot(steps, [e["collision_rate"] for e in evaluations], "x:", color=colour, ms=3, alpha=0.7,
                label=f"{label}: collision")
        for previous, current in pairwise(evaluations):
            if current["penalty"] != previous["penalty"]:
                ax.axvline(previous["env_steps"] / 1000, color=colour, lw=0.8, alpha=0.5)
                ax.text(previous["env_steps"] / 1000, 1.02, f"lambda {current['penalty']:g}", fontsize=7, color=colour)
    for row in validation or []:
        name = Path(row["weights"]).stem
        if "steps_" in name:
            thousands = int(name.rsplit("_", 1)[1]) / 1000
            averaged = name.startswith("ema_")
            ax.plot(thousands, row["completion_mean"], "*", ms=9, color="black", mfc="none" if averaged else "black")
    if validation:
        ax.plot([], [], "*", color="black", label="validation courses (hollow: averaged network)")
    ax.axhline(0.8, color="grey", lw=0.8, ls="--", label="80 % (the paper's policy: 81.9 %)")
    ax.set(xlabel="env steps (thousands)", ylabel="greedy rate on held-out courses", ylim=(-0.02, 1.08),
           title="Rainbow learning curve (greedy evaluation, noise off)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # outside: the curves end bottom right
    fig.tight_layout()
    return save_figure(fig, path)
