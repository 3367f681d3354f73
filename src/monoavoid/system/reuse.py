"""`evaluate --reuse CSV`: take from another evaluation the episodes in which the safety layer never acted.

Until its first hand-over (or shield step, `--shield`) a guarded system flies exactly as its nominal pilot alone:
`HybridPilot` passes the pilot's action through and the contingency only watches (the remembering expert and the
A* planner map what they see; neither acts). So an episode with no hand-over is the same flight, step for step,
whichever contingency the system has, and the same flight as the nominal pilot alone. Measured before this was
written: all 996 such episodes of hybrid-expert on the suite equal `rl`'s on the same seeds in every column, the
depth CNN's error to the last digit; on Table 6's 1000 courses hybrid-expert never hands over and its 1000 rows
are `rl`'s.

Which rows may be taken (`reusable_rows`), from a source evaluation S into this one, T:
- T and S fly the same nominal pilot (`SystemConfig.nominal`; for the Rainbow pilot, the same weights), the same
  depth (mode and CNN weights) and the same course;
- T is the nominal pilot alone (rl, straight): S is it too, or any system guarding it;
- T is guarded (hybrid-expert, hybrid-astar, expert-only, astar-only): S is guarded with the same trigger (the
  same predictor weights and threshold, or the same corridor range); the pilot alone says nothing about when a
  predictor would have fired, so its rows are refused.
A source that flew at a lower threshold also qualifies: where it never reached its threshold, it never reached a
higher one (a threshold sweep flies the lowest first; each higher one flies only the episodes that alarmed).
Only rows with no hand-over and no shield step are taken (`untouched`), the others are flown; all rows are taken
when every setting the target reads is the source's and this same clean git revision flew them (the same
evaluation written elsewhere, e.g. by `train-safety`'s validation; a contingency's code is not a setting,
`same_code`).
"""

from __future__ import annotations

import json
from pathlib import Path

from monoavoid.weights_io import read_json

ALONE = ("rl", "straight")
GUARDED = ("hybrid-expert", "hybrid-astar", "expert-only", "astar-only")


def _nominal(system: str) -> str:
    """The pilot `system` is built around (`SystemConfig.nominal`, the one rule for it)."""
    from monoavoid.system.systems import SystemConfig

    return SystemConfig(system=system).nominal


def _with_defaults(system: dict) -> dict:
    from dataclasses import asdict

    from monoavoid.system.systems import RECORDED_SINCE, SystemConfig

    return {**asdict(SystemConfig()), **RECORDED_SINCE, **system}  # a setting it predates flew at its default


def same_evaluation(target: dict, source: dict) -> bool:
    """Every setting the target's system reads is the source's: all its rows are this evaluation's, hand-overs
    and all (the same system flown into another CSV, e.g. a validation that `train-safety` flew)."""
    from monoavoid.system.systems import unused_settings

    t, s = target["system"], _with_defaults(source["system"])
    # The course is compared resolved (`_differences`), not by name; the threshold always (HybridPilot reads it
    # with the corridor trigger too, whose alarm is 0 or 1).
    unused = unused_settings(t["system"], t["trigger"]) - {"threshold"} | {"course"}
    return (all(s.get(k) == v for k, v in t.items() if k not in unused and not k.endswith("_weights"))
            and _differences(target, source) == [])


def _differences(target: dict, source: dict) -> list[str]:
    """What makes the source's nominal flights not the target's: depth, the weights the flight reads, the
    course, and for a guarded target the trigger (a source that never alarmed at threshold t never alarms at a
    higher one, so a lower source threshold is allowed)."""
    t, s = target["system"], _with_defaults(source["system"])
    differ = [f"depth {s['depth']!r} (here {t['depth']!r})"] if s["depth"] != t["depth"] else []
    sha_s, sha_t = source.get("weights_sha256") or {}, target["weights_sha256"]
    learned = t["system"] in GUARDED and t["trigger"] == "learned"
    for role in ["depth", "policy"] + (["collision"] if learned else []):
        if role in sha_t and role not in sha_s:
            differ.append(f"{role} weights of unknown content (its settings predate weights digests)")
        elif sha_t.get(role) != sha_s.get(role):
            differ.append(f"{role} weights {s.get(f'{role}_weights')} (here {t.get(f'{role}_weights')})")
    if t["system"] in GUARDED:
        if s["trigger"] != t["trigger"]:
            differ.append(f"trigger {s['trigger']!r} (here {t['trigger']!r})")
        elif not s["threshold"] <= t["threshold"]:
            differ.append(f"threshold {s['threshold']} (above this one's {t['threshold']}: where it stayed quiet, "
                          "this one may have fired)")
        elif not learned and s["trigger_range_m"] != t["trigger_range_m"]:
            differ.append(f"trigger range {s['trigger_range_m']} m (here {t['trigger_range_m']} m)")
    if json.loads(json.dumps(source.get("course"))) != json.loads(json.dumps(target["course"])):
        differ.append("course (its resolved course differs from this one's)")
    return differ


def check_reusable(target: dict, source: dict, source_csv: Path) -> None:
    """Refuse (ValueError naming what differs) a source whose no-hand-over episodes are not the target's flights.
    `target` and `source` are `evaluation.resolved_settings` dicts (the source's as saved beside its CSV)."""
    t, s = target["system"]["system"], source["system"]["system"]
    where = f"--reuse {source_csv}"
    if t not in ALONE + GUARDED:
        raise ValueError(f"{where}: {t} is neither a nominal pilot alone ({', '.join(ALONE)}) nor a system guarding "
                         f"one ({', '.join(GUARDED)}); no other evaluation flies its episodes")
    if s not in ALONE + GUARDED or _nominal(s) != _nominal(t):
        raise ValueError(f"{where} flew {s}, whose nominal pilot is not {t}'s ({_nominal(t)}); its episodes are "
                         "not this system's flights")
    if t in GUARDED and s in ALONE:
        raise ValueError(f"{where} flew {s} alone, which does not say when {t}'s predictor would have fired; reuse "
                         "an evaluation of a guarded system with the same trigger")
    differ = _differences(target, source)
    if differ:
        raise ValueError(f"{where} was flown with another {'; another '.join(differ)}: its episodes are not this "
                         "system's flights; reuse an evaluation that differs only in the contingency")


def same_code(revisions: list[str] | None) -> bool:
    """The source's episodes were all flown by this checkout's clean revision. A contingency's code is not a
    setting, so only then are its hand-over rows this evaluation's too (measured: a fix to the expert, flown
    with `--reuse` of the same settings from before it, took every row and flew nothing). Unknown or dirty
    revisions (a `git archive` snapshot, uncommitted edits) give the episodes without a hand-over only."""
    from monoavoid.weights_io import git_revision

    here = git_revision()
    return here != "unknown" and not here.endswith("-dirty") and list(revisions or []) == [here]


NO_HANDOVER = {"handback_alarms": "0", "releases": "0", "shield_steps": "0", "last_controller": "nominal"}
"""What a row with no hand-over holds in the columns added after some CSVs were written."""


def untouched(row: dict) -> bool:
    """The safety layer never acted in this episode: no hand-over and no shield step (a row from before the
    shield existed flew none), so it is the nominal pilot's flight whatever contingency or shield a system has."""
    return row["activations"] == "0" and row.get("shield_steps") in (None, "", "0")


def reusable_rows(source_csv: str | Path, target: dict,
                  seeds: set[int]) -> tuple[dict[int, dict], list[str], list[str]]:
    """The rows of `source_csv` for `seeds` that are this evaluation's flights (those in which nothing handed
    over; all of them from the same evaluation flown by this revision), each marked with `reused_from` (the CSV
    that flew it, kept through a chain of reuses), the code revisions that flew them, and the depth CNN's
    precisions they were flown in ("unrecorded" before evaluations recorded it). ValueError if the
    source is missing, was flown otherwise (`check_reusable`), or lacks the depth CNN's error that this
    evaluation's rows carry."""
    from monoavoid.system.evaluation import read_rows

    path = Path(source_csv)
    settings = path.with_name(path.name + ".settings.json")
    if not path.exists():
        raise ValueError(f"--reuse {path}: no such file; name the per-episode CSV of an earlier evaluation")
    if not settings.exists():
        raise ValueError(f"--reuse {path}: no {settings.name} beside it, so what flew its episodes is unknown")
    source = read_json(settings, "restore it or reuse another evaluation")
    check_reusable(target, source, path)
    every_row = same_evaluation(target, source) and same_code(source.get("git_revisions"))
    rows = {seed: row for seed, row in read_rows(path, seeds).items() if every_row or untouched(row)}
    if target["system"]["depth"] == "estimated" and any(not row.get("depth_mae_m") for row in rows.values()):
        # Only the flown rows would carry it: the mean would describe the episodes that handed over.
        raise ValueError(f"--reuse {path}: its rows were flown before the depth CNN's error was recorded "
                         "(depth_mae_m); reuse a newer evaluation, or fly these episodes")
    for row in rows.values():
        if untouched(row):
            row.update({k: v for k, v in NO_HANDOVER.items() if not row.get(k)})
        row["reused_from"] = row.get("reused_from") or str(path)
    revisions = list(source.get("git_revisions") or ["unrecorded"])
    return rows, revisions, list(source.get("depth_precisions") or ["unrecorded"])
