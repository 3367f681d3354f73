"""One-off: add each step's track half width to collision shards collected before collectors kept it (77018aa).

The width is drawn at reset from the course and the episode's seed alone, so resetting the course with each
episode's seed gives exactly what the collector would have stored. `--check DIR` first compares this with the
widths a new collector stored in DIR (it must agree, or nothing is written). Each shard is rewritten atomically.
Usage: python extras/scripts/backfill_track_width.py --course mix --check CHECK_DIR DIR [DIR ...]
"""
import argparse
import json
import os
from pathlib import Path

import numpy as np

from monoavoid.sim.courses import course_values, load_course
from monoavoid.sim.env import StreetCourseEnv


def widths_for(env, episode):
    out = np.empty(len(episode), np.float32)
    for seed in np.unique(episode):
        obs, _ = env.reset(seed=int(seed))
        out[episode == seed] = float(obs["track_half_width"][0])
    return out


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--course", required=True)
    parser.add_argument("--check", required=True)
    parser.add_argument("dirs", nargs="+")
    args = parser.parse_args()
    env = StreetCourseEnv(load_course(args.course))
    for path in sorted(Path(args.check).glob("shard_*.npz")):
        with np.load(path) as shard:
            assert np.array_equal(widths_for(env, shard["episode"]), shard["track_half_width"]), path
    print("check passed:", args.check)
    for folder in args.dirs:
        manifest = json.loads((Path(folder) / "manifest.json").read_text())
        if manifest.get("course_config") != course_values(args.course):
            raise SystemExit(f"{folder} was not collected on course {args.course!r} (its manifest says "
                             f"{manifest['config'].get('course')!r}); nothing written")
        for path in sorted(Path(folder).glob("shard_*.npz")):
            with np.load(path) as shard:
                arrays = {k: shard[k] for k in shard.files}
            if "track_half_width" in arrays:
                continue
            arrays["track_half_width"] = widths_for(env, arrays["episode"])
            tmp = path.with_name(path.name + ".tmp")
            with open(tmp, "wb") as handle:
                np.savez(handle, **arrays)
            os.replace(tmp, path)
        print("backfilled", folder)


if __name__ == "__main__":
    main()
