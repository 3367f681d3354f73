"""What the counterfactual labels cost per episode (issue 19): each course seed flown three ways in one process
by `fly_hybrid_and_record`: every censored step from a flight of its own (`share_handover_flight=False`), the
steps before a hand-over sharing the hand-over's flight (the default), and that with `label_every=3`. Prints one
JSON line per seed: steps, contingency steps, hand-overs, outcome, (counterfactual env steps, CPU seconds) for
each way, and whether the labels agree (the shared ones equal the own ones; the thinned ones are a subset).
CPU seconds, not wall time, so that a busy machine still gives comparable figures.

    python benchmarks/counterfactual_cost.py --course paper --seeds 20900000 20900001 20900002
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from monoavoid.sim.wrappers import depth_key
from monoavoid.system.closed_loop import fly_hybrid_and_record
from monoavoid.system.systems import SystemConfig, make_system

WAYS = (("own", {"share_handover_flight": False}), ("shared", {}), ("shared_k3", {"label_every": 3}))

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--system", default="hybrid-expert", choices=["hybrid-expert", "hybrid-astar", "expert-only"])
    parser.add_argument("--course", default="paper")
    parser.add_argument("--seeds", type=int, nargs="+", default=[20_900_000, 20_900_001, 20_900_002])
    args = parser.parse_args()
    env, pilot = make_system(SystemConfig(system=args.system, course=args.course))
    try:
        for seed in args.seeds:
            ways, labels = {}, {}
            for name, options in WAYS:
                start = time.process_time()
                record = fly_hybrid_and_record(env, pilot, seed, depth_key("estimated"), **options)
                ways[name] = (int(record["cf_env_steps"][0]), round(time.process_time() - start, 1))
                labels[name] = record["cf"]
            thinned = labels["shared_k3"] >= 0
            agree = bool(np.array_equal(labels["own"], labels["shared"])
                         and np.array_equal(labels["shared_k3"][thinned], labels["own"][thinned]))
            controller = record["controller"]
            print(json.dumps({"system": args.system, "course": args.course, "seed": seed, "steps": len(controller),
                              "contingency_steps": int(controller.sum()),
                              "handovers": int((np.diff(np.r_[0, controller]) == 1).sum()),
                              "outcome": str(record["outcome"][0]), "cf_env_steps_and_cpu_s": ways,
                              "labels_agree": agree}), flush=True)
    finally:
        env.close()
