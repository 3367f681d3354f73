"""The learning curve: greedy completion (and collision) on the held-out seeds against env steps, per stage."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

from monoavoid.figures import pyplot, save_figure

COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:grey")


def stage_starts(penalty_schedule: str) -> list[tuple[int, float]]:
    """(env step, penalty) where each curriculum stage after the first begins, from `--penalty-schedule`."""
    from monoavoid.policy.training import parse_schedule

    stages = parse_schedule(penalty_schedule)
    starts, total = [], 0
    for (_, steps), (penalty, _) in pairwise(stages):
        total += steps
        starts.append((total, penalty))
    return starts


def plot_learning_curve(runs: dict[str, list[dict]], path: str | Path, validation: list[dict] | None = None,
                        stages: dict[str, list[tuple[int, float]]] | None = None) -> Path:
    """`runs`: label -> training evaluations (dicts with env_steps, completion_rate, collision_rate, penalty);
    `validation`: select-policy candidates (weights path, completion_mean, and `run`: the label of the run they
    came from, if any), drawn as stars at their env steps in their run's colour (filled: the raw network, hollow:
    its averaged twin); `stages`: label -> `stage_starts` (else a new penalty is marked at the last evaluation
    before it)."""
    if len(runs) > len(COLOURS):
        raise ValueError(f"at most {len(COLOURS)} runs fit one learning curve, got {len(runs)}")
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9.5, 4))
    colours = dict(zip(runs, COLOURS, strict=False))
    for label, evaluations in runs.items():
        colour = colours[label]
        steps = [e["env_steps"] / 1000 for e in evaluations]
        ax.plot(steps, [e["completion_rate"] for e in evaluations], "o-", color=colour, ms=3,
                label=f"{label}: completion")
        ax.plot(steps, [e["collision_rate"] for e in evaluations], "x:", color=colour, ms=3, alpha=0.7,
                label=f"{label}: collision")
        if stages and label in stages:
            marks = [(step, penalty) for step, penalty in stages[label] if steps and step <= 1000 * steps[-1]]
        else:
            marks = [(previous["env_steps"], current["penalty"]) for previous, current in pairwise(evaluations)
                     if current["penalty"] != previous["penalty"]]
        for step, penalty in marks:
            ax.axvline(step / 1000, color=colour, lw=0.8, alpha=0.5)
            ax.text(step / 1000, 1.02, f"lambda {penalty:g}", fontsize=7, color=colour)
    for row in validation or []:
        name = Path(row["weights"]).stem
        if "steps_" in name:
            thousands = int(name.rsplit("_", 1)[1]) / 1000
            colour = colours.get(row.get("run") or "", "black")
            ax.plot(thousands, row["completion_mean"], "*", ms=9, color=colour,
                    mfc="none" if name.startswith("ema_") else colour)
    if validation:
        ax.plot([], [], "*", color="black", label="validation courses (hollow: averaged network)")
    ax.axhline(0.8, color="grey", lw=0.8, ls="--", label="80 % (the paper's policy: 81.9 %)")
    ax.set(xlabel="env steps (thousands)", ylabel="greedy rate on held-out courses", ylim=(-0.02, 1.08),
           title="Rainbow learning curve (greedy evaluation, noise off)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # outside: the curves end bottom right
    fig.tight_layout()
    return save_figure(fig, path)
