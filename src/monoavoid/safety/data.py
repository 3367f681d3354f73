"""The collision predictor's data set: shards written by `monoavoid collect-collision`
(`monoavoid.system.collect_collision`), read back with labels made at load time (`labels.episode_labels`), so the
horizon can change without recollecting.

A shard (`shard_NNNNN.npz`) holds whole episodes: per step the 160-vector the pilot saw (`features`), the paper
action nearest to what it flew (`actions`), whether that step ended in a collision (`collided`), the course seed
(`episode`), the step index (`step`) and the episode's track half width (`track_half_width`, metres: what a
predictor reading the track's edges needs; shards from before it was kept lack it); and one `outcome` per
episode. A hybrid's shards (`collect-collision
--system S`) also hold `cf`: the counterfactual label of each censored step (system/closed_loop.py), `CF_NONE`
where none is needed, `CF_SKIPPED` where the collector passed over a censored step (`--label-every`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monoavoid.safety.labels import HORIZON_STEPS, episode_labels

SOURCE_SHIFT = 40  # episode ids of the n-th folder loaded together are course seed + (n << 40)
CF_NONE = -1
"""`cf` of a step whose real outcome is the nominal pilot's own (not censored): its observed label stands."""
CF_SKIPPED = -2
"""`cf` of a censored step the collector left unlabelled (`label_every` > 1): no label is known for it."""


def track_half_width_of(obs: dict[str, np.ndarray]) -> float:
    """The observation's track half width (metres), as a shard keeps it; NaN from an env that does not give one
    (a predictor reading the track's edges then refuses the data, naming why)."""
    width = obs.get("track_half_width")
    return float(np.asarray(width).reshape(-1)[0]) if width is not None else float("nan")


BACKFILL_SCRIPT = "extras/scripts/backfill_track_width.py"


def folders_without_track_width(dirs: Sequence[str | Path]) -> list[str]:
    """The folders some shard of which lacks `track_half_width` (collected before collectors kept it); cheap: only
    each shard's list of arrays is read."""
    missing = []
    for folder in dirs:
        for path in sorted(Path(folder).glob("shard_*.npz")):
            with np.load(path) as shard:
                if "track_half_width" not in shard.files:
                    missing.append(str(folder))
                    break
    return missing


def check_track_width(dirs: Sequence[str | Path]) -> None:
    """ValueError naming the folders a predictor reading the track's edges cannot train on, and the ways out."""
    missing = folders_without_track_width(dirs)
    if missing:
        raise ValueError(f"inputs 'track' need each step's track half width, which {', '.join(missing)} lack(s) "
                         f"(collected before collectors kept it): collect anew into a new folder, or add it with "
                         f"`python {BACKFILL_SCRIPT} --course COURSE --check FRESH_FOLDER {' '.join(missing)}` "
                         f"(a source checkout), or train with inputs 'paper'")


def shard_name(index: int) -> str:
    return f"shard_{index:05d}.npz"


def shard_ok(path: Path, episodes: int | None = None) -> bool:
    """Whether `path` is a whole, readable shard (of exactly `episodes` episodes, when given): a corrupt or
    truncated file (a kill mid-write, a bad disk) or a shard of an earlier, shorter collection is not."""
    import zipfile

    if not path.exists():
        return False
    try:
        with np.load(path) as shard:
            if "features" not in shard or "outcome" not in shard or not len(shard["features"]):
                return False
            return episodes is None or len(shard["outcome"]) == episodes
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return False


@dataclass
class CollisionData:
    features: np.ndarray  # [N, 160] float32
    actions: np.ndarray  # [N] int64 paper action index
    collided: np.ndarray  # [N] bool: this step ended in a collision
    episode: np.ndarray  # [N] episode id: course seed + (index of the source folder << 40), unique across folders
    step: np.ndarray  # [N]
    labels: np.ndarray  # [N] bool: collision within the horizon
    outcomes: dict[int, str]  # episode id -> outcome
    known: np.ndarray  # [N] bool: the label is known (False: a censored step left unlabelled, `CF_SKIPPED`)
    """Frames of unknown label stay in the data (they are the history of the frames after them) but are never
    trained or scored on."""
    track_half_width: np.ndarray  # [N] float32 metres; NaN where the shard did not keep it (older collections)

    @property
    def episodes(self) -> int:
        return len(self.outcomes)

    def subset(self, mask: np.ndarray) -> CollisionData:
        seeds = set(np.unique(self.episode[mask]).tolist())
        return CollisionData(self.features[mask], self.actions[mask], self.collided[mask], self.episode[mask],
                             self.step[mask], self.labels[mask], {s: o for s, o in self.outcomes.items() if s in seeds},
                             self.known[mask], self.track_half_width[mask])


FAILURES = {"collision": ("collision",), "failure": ("collision", "out_of_bounds")}
"""What a positive label warns of: a collision (the paper's) or any failure (a collision or leaving the track)."""


def load_collision_data(*dirs: str | Path, horizon: int = HORIZON_STEPS, labels: str = "collision",
                        counterfactual: bool = False) -> CollisionData:
    """All shards of one or more `collect-collision` folders, with labels for `horizon`: a step is positive when
    an event of `FAILURES[labels]` ends its episode within `horizon` steps (labels made here, at load time, from
    each episode's stored outcome, so old data serve either kind)."""
    if labels not in FAILURES:
        raise ValueError(f"labels must be one of {', '.join(FAILURES)}, got {labels!r}")
    if counterfactual and (labels != "failure" or horizon != HORIZON_STEPS):
        raise ValueError(f"counterfactual labels say whether the nominal pilot's flight failed (a collision or out of "
                         f"bounds) within {HORIZON_STEPS} steps: use them with labels='failure' and that horizon")
    cf_parts: list[np.ndarray] = []
    width_parts: list[np.ndarray] = []
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("features", "actions", "collided", "episode", "step")}
    outcomes: dict[int, str] = {}
    for source, folder in enumerate(dirs):
        folder = Path(folder)
        files = sorted(folder.glob("shard_*.npz"))
        if not files:
            raise FileNotFoundError(f"no collision shards in {folder}; make them with "
                                    f"`monoavoid collect-collision --pilot rl|straight --out {folder}`")
        for file in files:
            if not shard_ok(file):
                raise ValueError(f"collision shard {file} is corrupt or truncated; rerun the `monoavoid "
                                 f"collect-collision ... --out {folder}` that made it (it re-collects that shard)")
            with np.load(file) as shard:
                for key in parts:
                    parts[key].append(shard[key])
                n = len(shard["features"])
                width_parts.append(shard["track_half_width"].astype(np.float32) if "track_half_width" in shard
                                   else np.full(n, np.nan, np.float32))
                if counterfactual:  # a shard without them (a pilot flying alone: nothing censored) keeps its own
                    cf_parts.append(shard["cf"] if "cf" in shard else np.full(n, CF_NONE, np.int8))
                parts["episode"][-1] = parts["episode"][-1] + (source << SOURCE_SHIFT)
                episode = parts["episode"][-1]
                starts = np.flatnonzero(np.r_[True, np.diff(episode) != 0])
                if len(starts) != len(shard["outcome"]):
                    raise ValueError(f"collision shard {file} holds the frames of {len(starts)} episodes but "
                                     f"{len(shard['outcome'])} outcomes; re-collect it (delete it and rerun the "
                                     f"`monoavoid collect-collision ... --out {folder}` that made it)")
                for seed, outcome in zip(episode[starts], shard["outcome"], strict=True):
                    outcomes[int(seed)] = str(outcome)
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    events = arrays["collided"].astype(bool)
    if labels != "collision":
        episode = arrays["episode"]
        last = np.r_[episode[1:] != episode[:-1], True]  # each episode's final step
        failed = np.array([outcomes[int(e)] in FAILURES[labels] for e in episode[last]])
        events = events.copy()
        events[np.flatnonzero(last)[failed]] = True
    positive = episode_labels(events, arrays["episode"], horizon)
    known = np.ones(len(positive), bool)
    if counterfactual:  # where the hand-over censored the real outcome, what the nominal pilot's own flight did
        cf = np.concatenate(cf_parts)
        positive = np.where(cf >= 0, cf == 1, positive)
        known = cf != CF_SKIPPED
    return CollisionData(arrays["features"], arrays["actions"].astype(np.int64), arrays["collided"].astype(bool),
                         arrays["episode"], arrays["step"], positive, outcomes, known, np.concatenate(width_parts))
