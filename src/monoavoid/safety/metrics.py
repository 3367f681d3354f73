"""Collision-predictor metrics: the paper's balanced-batch protocol and the figures on the natural balance."""

from __future__ import annotations

from typing import Any

import numpy as np


def _safe(num: float, den: float) -> float:
    return float(num / den) if den > 0 else float("nan")


def binary_cross_entropy(p: np.ndarray, labels: np.ndarray) -> float:
    p = np.clip(np.asarray(p, np.float64), 1e-7, 1 - 1e-7)
    y = np.asarray(labels, bool)
    return float(-np.mean(np.where(y, np.log(p), np.log(1 - p))))


def confusion_metrics(p: np.ndarray, labels: np.ndarray, threshold: float = 0.5) -> dict:
    """Accuracy, precision, recall, F1 and cross entropy of predictions `p` against `labels`."""
    y = np.asarray(labels, bool)
    alarm = np.asarray(p) > threshold
    tp, fp = int(np.sum(alarm & y)), int(np.sum(alarm & ~y))
    fn, tn = int(np.sum(~alarm & y)), int(np.sum(~alarm & ~y))
    precision, recall = _safe(tp, tp + fp), _safe(tp, tp + fn)
    return {"accuracy": _safe(tp + tn, len(y)), "precision": precision, "recall": recall,
            "f1": _safe(2 * tp, 2 * tp + fp + fn), "cross_entropy": binary_cross_entropy(p, y),
            "tp": tp, "fp": fp, "fn": fn, "tn": tn}


def paper_protocol(p: np.ndarray, labels: np.ndarray, batches: int = 25_000, negatives: int = 24, positives: int = 8,
                   seed: int = 0, threshold: float = 0.5) -> dict:
    """The paper's evaluation: `batches` batches of 24 negative + 8 positive frames drawn (with replacement)
    from the test frames; accuracy, precision, recall, F1 and cross entropy pooled over all batches, and
    TPR/TNR/FPR/FNR as fractions of the batch (the paper's Table 5 reports them so: TPR 0.239 ~ 8/32 x recall)."""
    y = np.asarray(labels, bool)
    pos, neg = np.flatnonzero(y), np.flatnonzero(~y)
    if len(pos) == 0 or len(neg) == 0:
        raise ValueError(f"the test frames hold {len(pos)} positive and {len(neg)} negative frames; both are needed "
                         "(collect more episodes)")
    rng = np.random.default_rng(seed)
    idx = np.concatenate([rng.choice(neg, (batches, negatives)), rng.choice(pos, (batches, positives))], axis=1)
    pb, yb = np.asarray(p)[idx], y[idx]
    result = confusion_metrics(pb.ravel(), yb.ravel(), threshold)
    size = negatives + positives
    per_batch = {"tpr": result["tp"], "tnr": result["tn"], "fpr": result["fp"], "fnr": result["fn"]}
    result.update({k: v / (batches * size) for k, v in per_batch.items()})
    batch_f1 = []
    alarm = pb > threshold
    tp = np.sum(alarm & yb, 1)
    fp = np.sum(alarm & ~yb, 1)
    fn = np.sum(~alarm & yb, 1)
    batch_f1 = 2 * tp / np.maximum(2 * tp + fp + fn, 1)
    result["f1_batch_mean"] = float(np.mean(batch_f1))
    result["f1_batch_se"] = float(np.std(batch_f1) / np.sqrt(batches))
    result.update(batches=batches, negatives_per_batch=negatives, positives_per_batch=positives,
                  distinct_positive_frames=len(pos), distinct_negative_frames=len(neg))
    return result


def protocol_interval(p: np.ndarray, labels: np.ndarray, episode: np.ndarray, threshold: float = 0.5,
                      resamples: int = 2_000, seed: int = 0, negatives: int = 24, positives: int = 8) -> dict:
    """95 % intervals of the paper protocol's precision, recall and F1 over which episodes the test set holds.

    The protocol's batches draw frames of a fixed test set, so repeating them only removes the batch noise; the
    larger uncertainty is which courses (and so which collisions) the test set happened to hold. This resamples
    whole episodes with replacement and evaluates each resample by the protocol's expectation: with recall r and
    false-positive rate f, a batch holds 8r true positives, 8(1 - r) misses and 24f false alarms (it matches the
    25,000-batch figure to within its batch noise, about 0.0003 in F1)."""
    y = np.asarray(labels, bool)
    alarm = np.asarray(p) > threshold
    _, which = np.unique(np.asarray(episode), return_inverse=True)
    n = int(which.max()) + 1 if len(which) else 0
    counts = np.stack([np.bincount(which, weights=w, minlength=n) for w in (alarm & y, y, alarm & ~y, ~y)])

    def figures(weights: np.ndarray) -> np.ndarray:
        tp, pos, fp, neg = counts @ weights
        recall, fpr = tp / pos, fp / neg
        hits, misses, false = positives * recall, positives * (1 - recall), negatives * fpr
        return np.array([hits / (hits + false), recall, 2 * hits / (2 * hits + false + misses)])

    rng = np.random.default_rng(seed)
    draws = np.array([figures(np.bincount(rng.integers(0, n, n), minlength=n).astype(float)) for _ in range(resamples)])
    draws = draws[np.isfinite(draws).all(axis=1)]  # a resample with no positive frame has no recall
    point = figures(np.ones(n))
    result: dict[str, Any] = {"episodes": n, "resamples": len(draws)}
    for k, name in enumerate(("precision", "recall", "f1")):
        low, high = np.percentile(draws[:, k], [2.5, 97.5])
        result[name] = float(point[k])
        result[f"{name}_95"] = [float(low), float(high)]
    return result


def roc_auc(p: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve (Mann-Whitney, ties counted half)."""
    y = np.asarray(labels, bool)
    p = np.asarray(p, np.float64)
    order = np.argsort(p, kind="mergesort")
    ranks = np.empty(len(p))
    sorted_p = p[order]
    # average ranks of ties
    _, first, counts = np.unique(sorted_p, return_index=True, return_counts=True)
    avg = first + (counts - 1) / 2.0 + 1
    ranks[order] = np.repeat(avg, counts)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def average_precision(p: np.ndarray, labels: np.ndarray) -> float:
    """Area under the precision-recall curve as the mean precision at each positive (sklearn's definition)."""
    y = np.asarray(labels, bool)
    if not y.any():
        return float("nan")
    order = np.argsort(-np.asarray(p), kind="mergesort")
    hits = y[order]
    precision_at = np.cumsum(hits) / np.arange(1, len(hits) + 1)
    return float(np.mean(precision_at[hits]))


def reliability(p: np.ndarray, labels: np.ndarray, bins: int = 10) -> dict:
    """Per probability bin: mean prediction, observed positive frequency and count (for a reliability diagram)."""
    p = np.asarray(p, np.float64)
    y = np.asarray(labels, bool)
    which = np.minimum((p * bins).astype(int), bins - 1)
    rows: list[dict[str, Any]] = []
    for b in range(bins):
        m = which == b
        rows.append({"low": b / bins, "high": (b + 1) / bins, "count": int(m.sum()),
                     "mean_prediction": float(p[m].mean()) if m.any() else None,
                     "observed_frequency": float(y[m].mean()) if m.any() else None})
    weights = np.array([r["count"] for r in rows], float) / max(len(p), 1)
    gaps = [abs(r["mean_prediction"] - r["observed_frequency"]) if r["count"] else 0.0 for r in rows]
    return {"bins": rows, "expected_calibration_error": float(np.sum(weights * np.array(gaps)))}


def alarm_statistics(p: np.ndarray, labels: np.ndarray, collided: np.ndarray, episode: np.ndarray,
                     threshold: float = 0.5, known: np.ndarray | None = None) -> dict:
    """Per episode: the warning lead time of each collision and the false alarms.

    Lead time: the number of steps from the start of the alarm run (consecutive steps with p > threshold) that
    is still on at the colliding step, to the collision (1 = alarm only at the last step; 0 = missed).
    A false alarm is an alarm run with no positive-labelled step in it: no collision followed within the
    horizon while it lasted (a run that starts a step or two before the horizon and goes on into it is a
    correct, early warning). With `known` (False where a step's label was never computed), a run with no
    positive step is false only if every step of it is known; the others are counted apart, as undetermined."""
    p = np.asarray(p)
    alarm = p > threshold
    labels = np.asarray(labels, bool)
    collided = np.asarray(collided, bool)
    episode = np.asarray(episode)
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    ends = np.r_[starts[1:], len(episode)]
    known = np.ones(len(labels), bool) if known is None else np.asarray(known, bool)
    lead_times, false_alarms, episodes_with_false_alarm, undetermined = [], [], 0, 0
    for start, end in zip(starts, ends, strict=True):
        a = alarm[start:end]
        rising = np.flatnonzero(a & ~np.r_[False, a[:-1]])
        falling = np.flatnonzero(a & ~np.r_[a[1:], False]) + 1  # one past the last alarm step of each run
        run_labels, run_known = labels[start:end], known[start:end]
        unwarranted = [(r, f) for r, f in zip(rising, falling, strict=True) if not run_labels[r:f].any()]
        false = sum(bool(run_known[r:f].all()) for r, f in unwarranted)
        undetermined += len(unwarranted) - false
        false_alarms.append(false)
        episodes_with_false_alarm += false > 0
        if collided[end - 1]:
            lead_steps = 0
            k = end - 1 - start
            while k >= 0 and a[k]:
                lead_steps += 1
                k -= 1
            lead_times.append(lead_steps)
    lead = np.asarray(lead_times, int)
    return {"collision_episodes": len(lead), "missed_collisions": int(np.sum(lead == 0)),
            "lead_time_steps": lead.tolist(),
            "lead_time_median_steps": float(np.median(lead[lead > 0])) if np.any(lead > 0) else None,
            "false_alarms_per_episode": float(np.mean(false_alarms)) if false_alarms else float("nan"),
            "undetermined_alarms": undetermined,
            "episodes_with_false_alarm_rate": episodes_with_false_alarm / max(len(starts), 1),
            "episodes": len(starts)}


def natural_balance(p: np.ndarray, labels: np.ndarray, threshold: float = 0.5) -> dict:
    result = confusion_metrics(p, labels, threshold)
    result.update(auroc=roc_auc(p, labels), average_precision=average_precision(p, labels),
                  frames=len(labels), positive_frames=int(np.sum(labels)))
    return result
