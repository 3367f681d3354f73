"""REPORT.md: the reproduced tables beside the paper's, the plots, the machine and the wall-clock."""

from __future__ import annotations

from pathlib import Path

from monoavoid.system import paper_figures as paper
from monoavoid.weights_io import atomic_write_text

TABLE5_COLUMNS = {"rl": "ours, RL pilot (hybrids' predictor)", "rl_3frame": "ours, RL pilot (3 frames)",
                  "rl_4frame": "ours, RL pilot (4 frames, 3000 episodes)",
                  "rl_ensemble": "ours, RL pilot (6 x 4 frames, 5000 episodes)",
                  "rl_ema": "ours, RL pilot (6 x 4 frames, averaged weights, 6000 episodes)",
                  "rl_paper": "ours, RL pilot (single frame, 2000 episodes)", "straight": "ours, straight pilot"}


def _pct(value) -> str:
    return "-" if value is None else f"{100 * value:.1f} %"


def _length(summary: dict) -> str:
    mean = summary.get("episode_length_mean")
    return "-" if mean is None else f"{mean:.1f} +- {summary.get('episode_length_se') or 0:.1f}"


def plot_threshold_sweep(sweep: dict[str, dict], path: str | Path) -> Path:
    from monoavoid.figures import pyplot, save_figure

    plt = pyplot()
    thresholds = sorted(sweep, key=float)
    x = [float(t) for t in thresholds]
    fig, ax1 = plt.subplots(figsize=(7, 4))
    ax1.plot(x, [sweep[t]["completion_rate"] for t in thresholds], "o-", color="tab:green", label="completion")
    ax1.plot(x, [sweep[t]["collision_rate"] for t in thresholds], "s-", color="tab:red", label="collision")
    ax1.plot(x, [sweep[t]["contingency_activation_rate"] for t in thresholds], "^:", color="tab:orange",
             label="episodes with a contingency activation")
    ax1.set(xlabel="P(collision) threshold", ylabel="rate", ylim=(-0.02, 1.02))
    ax2 = ax1.twinx()
    ax2.plot(x, [sweep[t]["episode_length_mean"] or float("nan") for t in thresholds], "d--", color="tab:blue",
             label="completed length")
    ax2.set_ylabel("completed episode length (steps)", color="tab:blue")
    episodes = sweep[thresholds[0]]["episodes"]
    ax1.set_title(f"hybrid-expert: the threshold trade-off ({episodes} paired courses per point)")
    lines = ax1.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
    labels = ax1.get_legend_handles_labels()[1] + ax2.get_legend_handles_labels()[1]
    ax1.legend(lines, labels, fontsize=7, loc="center right")
    fig.tight_layout()
    return save_figure(fig, path)


def write_report(results: dict, path: Path) -> Path:
    lines = ["# monoavoid: the paper's tables, reproduced", ""]
    m = results["machine"]
    lines += [f"Machine: {m['cpu']}, {m['cores']} cores, no GPU; Python {m['python']}, torch {m['torch']}, "
              f"MuJoCo {m['mujoco']} ({m['gl'] or 'default'} rendering). Git revision {results['git_revision']}.",
              f"Weights: {'retrained from scratch' if results['config']['retrain'] else 'shipped'}. "
              f"Course seeds {results['config']['seed']}+ (paired across systems). Rates are over episodes; "
              "lengths are over completed episodes (10 Hz steps, +- one standard error).", ""]
    if "depth" in results:
        d = results["depth"]
        lines += ["## Table 2: depth CNN", "", "| | MAE | MSE | RMSLE | Huber |", "|---|---|---|---|---|",
                  "| paper | 0.147 | 0.043 | 0.102 | 0.022 |",
                  "| ours | " + " | ".join(f"{d[k]:.4f} +- {d.get(k + '_se', 0):.4f}"
                                           for k in ("mae", "mse", "rmsle", "huber")) + " |",
                  "",
                  f"{d['config']['frames']} frames from {d['courses']} fresh courses (seeds {d['config']['seed']}+); "
                  f"in metres: MAE {d.get('mae_m', float('nan')):.2f} m, "
                  f"delta<1.25 {100 * d.get('delta_1.25', float('nan')):.1f} %.",
                  "", "![depth](depth_figure.png)", ""]
    if "policy" in results:
        lines += ["## Table 3: Rainbow policy alone", "",
                  "| lambda | depth | episodes | collision | OOB | timeout | completion | length | paper completion "
                  "| paper length |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for label in ("20 estimated", "30 estimated", "40 estimated", "20 true"):
            s = results["policy"][label]
            lam, depth = label.split()
            ref = paper.TABLE3_POLICY[(lam, depth)]
            lines.append(f"| {lam} | {depth} | {s['episodes']} | {_pct(s['collision_rate'])} | "
                         f"{_pct(s['out_of_bounds_rate'])} | {_pct(s['timeout_rate'])} | "
                         f"{_pct(s['completion_rate'])} | {_length(s)} | {_pct(ref[3])} | "
                         f"{ref[4]} +- {ref[5]} |")
        lines += ["", "Training (from the policy sidecars):", ""]
        for label, t in results["policy"].get("training", {}).items():
            lines.append(f"- {label}: {t.get('training_env_steps_run')} env steps, "
                         f"{(t.get('training_wall_clock_s') or 0) / 60:.0f} min, first 80 % greedy completion at "
                         f"{t.get('first_80_steps')} env steps, shipped policy selected at "
                         f"{t.get('selected_at_env_steps')} "
                         f"({t.get('machine')})")
        lines += ["", "![learning curve](learning_curve.png)", ""]
    if "collision" in results:
        c = results["collision"]
        columns = [k for k in TABLE5_COLUMNS if k in c]
        lines += ["## Table 5: collision predictor (paper protocol: 25,000 batches of 24 negative + 8 positive frames)",
                  "",
                  "| metric | paper | " + " | ".join(TABLE5_COLUMNS[k] for k in columns) + " |",
                  "|---|---|" + "---|" * len(columns)]
        lines.append("| fresh episodes | - | " + " | ".join(str(c[k]["data"]["episodes"]) for k in columns) + " |")
        for key, paper_value in paper.TABLE5_COLLISION.items():
            lines.append(f"| {key} | {paper_value} | " + " | ".join(f"{c[k][key]:.3f}" for k in columns) + " |")
            if key == "f1":  # how far F1 could move with other courses (older caches lack the interval)
                lines.append("| f1, 95 % over episodes | - | " + " | ".join(
                    "{:.3f}-{:.3f}".format(*c[k]["interval"]["f1_95"]) if "interval" in c[k] else "-"
                    for k in columns) + " |")
        lines += ["", "On the natural class balance (every frame of the fresh episodes, threshold 0.5):", "",
                  "| pilot | frames | positive | precision | recall | F1 | AUROC | AP | false alarms / episode "
                  "| missed collisions |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for pilot in columns:
            n, a = c[pilot]["natural"], c[pilot]["alarms"]
            lines.append(f"| {TABLE5_COLUMNS[pilot]} | {n['frames']} | {n['positive_frames']} | "
                         f"{n['precision']:.3f} | {n['recall']:.3f} | "
                         f"{n['f1']:.3f} | {n['auroc']:.3f} | {n['average_precision']:.3f} | "
                         f"{a['false_alarms_per_episode']:.2f} | "
                         f"{a['missed_collisions']} of {a['collision_episodes']} |")
        lines += [""] + [f"![{k}](collision_{k}.png)\n" for k in columns]
    if "systems" in results:
        lines += ["## Table 6: the systems", "", "| | " + " | ".join(results["systems"]) + " |",
                  "|---|" + "---|" * len(results["systems"])]
        lines.append("| episodes | " + " | ".join(f"{s['episodes']} (paper 1000)"
                                                for s in results["systems"].values()) + " |")
        rows = [("collision", "collision_rate", 0), ("contingency collision", "contingency_collision_rate", 1),
                ("out of bounds", "out_of_bounds_rate", 2), ("timeout", "timeout_rate", 3),
                ("completion", "completion_rate", 4)]
        for title, key, i in rows:
            ours = " | ".join(f"{_pct(s[key])} (paper {_pct(paper.TABLE6_SYSTEMS[name][i])})"
                              for name, s in results["systems"].items())
            lines.append(f"| {title} | {ours} |")
        lengths = " | ".join(f"{_length(s)} (paper {paper.TABLE6_SYSTEMS[name][5]} +- {paper.TABLE6_SYSTEMS[name][6]})"
                             for name, s in results["systems"].items())
        lines.append(f"| completed length | {lengths} |")
        lines.append("| episodes with an activation | " + " | ".join(_pct(s["contingency_activation_rate"])
                                                                    for s in results["systems"].values()) + " |")
        lines.append("| wall-clock | " + " | ".join(f"{s['wall_clock_s'] / 60:.1f} min ({s['workers']} workers)"
                                                  for s in results["systems"].values()) + " |")
        lines += ["", "Contingency collision rate: collisions among episodes in which the contingency activated at "
                  "least once.", ""]
    if "sweep" in results:
        lines += ["## Threshold sweep (hybrid-expert)", "",
                  "| threshold | completion | collision | activated | length |", "|---|---|---|---|---|"]
        for t, s in sorted(results["sweep"].items(), key=lambda kv: float(kv[0])):
            lines.append(f"| {t} | {_pct(s['completion_rate'])} | {_pct(s['collision_rate'])} | "
                         f"{_pct(s['contingency_activation_rate'])} | {_length(s)} |")
        lines += ["", "![sweep](threshold_sweep.png)", ""]
    lines += ["## Wall-clock of this run", "",
              "Parts found already written (JSON) cost nothing here; each evaluation's own "
              "wall-clock is in its table.", "", "| part | minutes |", "|---|---|"]
    lines += [f"| {k} | {v / 60:.1f} |" for k, v in results["wall_clock_s"].items()]
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
