"""`monoavoid eval-collision`: the predictor on fresh-seed episodes flown by its pilot (no predictor in the loop).

Reports the paper's protocol (25,000 batches of 24 negative + 8 positive frames) with 95 % intervals over which
episodes the test set holds, the honest figures on the natural class balance, the reliability of its
probabilities, the warning lead time of each collision and the false alarms per episode; `collision_figure`
draws the reliability diagram and the lead-time histogram.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from monoavoid.safety.data import CollisionData
from monoavoid.safety.metrics import alarm_statistics, natural_balance, paper_protocol, protocol_interval, reliability
from monoavoid.safety.network import AnyCollisionNet
from monoavoid.safety.training import network_inputs, predict


def load_net(weights: str | Path) -> AnyCollisionNet:
    from monoavoid.safety.predictor import load_collision_net

    return load_collision_net(weights)[0]


def evaluate_collision(net: AnyCollisionNet, data: CollisionData, seed: int = 0, batches: int = 25_000,
                       threshold: float = 0.5) -> tuple[dict, np.ndarray]:
    """Figures of `net` on `data` (the frames of known label; the alarms of whole episodes); returns (figures,
    per-frame probabilities of every frame)."""
    p = predict(net, network_inputs(net, data), data.actions)
    known = data.known
    figures = paper_protocol(p[known], data.labels[known], batches=batches, seed=seed, threshold=threshold)
    figures["interval"] = protocol_interval(p[known], data.labels[known], data.episode[known], threshold)
    figures["natural"] = natural_balance(p[known], data.labels[known], threshold)
    figures["reliability"] = reliability(p[known], data.labels[known])
    # Whole episodes (alarm runs need every frame); an alarm is warranted only where a known label says so, and
    # false only where every label of its run is known.
    figures["alarms"] = alarm_statistics(p, data.labels & known, data.collided, data.episode, threshold, known)
    outcomes = list(data.outcomes.values())
    figures["data"] = {"episodes": data.episodes, "frames": int(known.sum()),
                       "positive_frames": int((data.labels & known).sum()), "unlabelled_frames": int((~known).sum()),
                       "collision_episodes": outcomes.count("collision"), "threshold": threshold}
    return figures, p


def collision_figure(figures: dict, path: str | Path, title: str = "") -> Path:
    from monoavoid.figures import pyplot, save_figure

    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    bins = [b for b in figures["reliability"]["bins"] if b["count"]]
    ax1.plot([0, 1], [0, 1], color="grey", ls="--", lw=1, label="perfectly calibrated")
    ax1.plot([b["mean_prediction"] for b in bins], [b["observed_frequency"] for b in bins], "o-", label="predictor")
    for b in bins:
        ax1.annotate(str(b["count"]), (b["mean_prediction"], b["observed_frequency"]), fontsize=7,
                     textcoords="offset points", xytext=(3, -9))
    ax1.set(xlabel="predicted P(collision within 10 steps)", ylabel="observed frequency", xlim=(0, 1), ylim=(0, 1),
            title=f"reliability (ECE {figures['reliability']['expected_calibration_error']:.3f}; frames per bin)")
    ax1.legend(loc="upper left", fontsize=8)
    lead = np.asarray(figures["alarms"]["lead_time_steps"], int)
    if len(lead):
        ax2.hist(lead, bins=np.arange(-0.5, max(lead.max(), 12) + 1.5, 1), color="tab:red", alpha=0.8)
    ax2.set(xlabel="warning lead time (steps of 0.1 s; 0 = missed)", ylabel="collisions",
            title=f"{figures['alarms']['collision_episodes']} collisions, "
                  f"{figures['alarms']['missed_collisions']} missed")
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)
