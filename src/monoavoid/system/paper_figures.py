"""The paper's published figures (Tables 2, 3, 5 and 6), for side-by-side tables. Rates are fractions."""

from __future__ import annotations

TABLE2_DEPTH = {"mae": 0.147, "mse": 0.043, "rmsle": 0.102, "huber": 0.022}

# lambda, depth -> collision, OOB, timeout, completion, completed length (mean, SE); 1000 episodes each.
TABLE3_POLICY = {
    ("20", "estimated"): (0.177, 0.024, 0.0, 0.799, 286.5, 3.6),
    ("30", "estimated"): (0.18, 0.0009, 0.0, 0.811, 295.8, 2.7),
    ("40", "estimated"): (0.185, 0.177, 0.04, 0.597, 321.4, 3.6),
    ("20", "true"): (0.094, 0.245, 0.0, 0.66, 308.2, 2.4),
}

TABLE5_COLLISION = {"accuracy": 0.982, "precision": 0.976, "recall": 0.954, "f1": 0.963, "cross_entropy": 0.057,
                    "tpr": 0.239, "tnr": 0.743, "fpr": 0.006, "fnr": 0.012}
TABLE5_DATA = {"frames": 295_183, "positive_frames": 1_890, "test_frames": 29_000, "test_positive_frames": 189}

# system -> collision, contingency collision, OOB, timeout, completion, completed length (mean, SE).
TABLE6_SYSTEMS = {
    "hybrid-astar": (0.055, 0.101, 0.001, 0.001, 0.842, 468.2, 5.4),
    "hybrid-expert": (0.018, 0.033, 0.0, 0.0, 0.949, 440.2, 3.2),
    "rl": (0.172, None, 0.009, 0.0, 0.819, 332.8, 0.1),
    "expert-only": (0.245, 0.361, 0.0, 0.002, 0.392, 617.2, 7.8),
}
