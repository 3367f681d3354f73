"""How well a collision predictor rates actions its pilot would not have chosen: its AUROC and average precision
on the steps of an `--explore` collection where a random action flew, beside those on the pilot's own steps.

    monoavoid collect-collision --pilot rl --course mix --explore 0.2 --episodes 100 --seed 23000000 \\
        --out data/collision_mix_explore
    python extras/scripts/explored_steps_rating.py data/collision_mix_explore --predictor collision_mix

A shield (`--shield`) flies the action the predictor rates safest; that is only as good as these ratings of the
random steps (docs/safety.md, "A shield before the expert").
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from monoavoid.safety.data import load_collision_data
from monoavoid.safety.metrics import average_precision, roc_auc
from monoavoid.safety.predictor import load_collision_net
from monoavoid.safety.training import network_inputs, predict


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", help="a collect-collision --explore folder")
    parser.add_argument("--predictor", default="collision_mix")
    parser.add_argument("--labels", default="failure", choices=["collision", "failure"])
    args = parser.parse_args()
    folder = Path(args.data)
    data = load_collision_data(folder, labels=args.labels)
    shards = sorted(folder.glob("shard_*.npz"))
    explored = np.concatenate([np.load(s)["explored"] for s in shards]).astype(bool)
    if explored.shape != data.labels.shape:
        raise SystemExit(f"{folder}: its shards' explored flags ({explored.shape}) do not match its steps "
                         f"({data.labels.shape}); collect it with --explore")
    net, _ = load_collision_net(args.predictor)
    p = predict(net, network_inputs(net, data), data.actions)
    report = {"predictor": args.predictor, "data": str(folder), "labels": args.labels, "steps": int(len(p))}
    for name, mask in (("pilot's own action", ~explored), ("random action", explored)):
        labels = data.labels[mask]
        report[name] = {"steps": int(mask.sum()), "positive": int(labels.sum()),
                        "auroc": roc_auc(p[mask], labels) if 0 < labels.sum() < len(labels) else None,
                        "average_precision": average_precision(p[mask], labels) if labels.any() else None}
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
