"""`monoavoid train-collision`: supervised training of the collision predictor.

Cross entropy; every batch holds 25 % positive and 75 % negative frames (the paper's sampling); a held-out
set of whole episodes (never single frames) picks the best checkpoint by the paper-protocol F1 (or, with
`select_by="average_precision"`, by average precision on the natural class balance). Checkpoints (network,
optimiser, counters) are written atomically and resume after a kill. `members` > 1 trains an ensemble: that
many networks from different seeds on one validation split, averaged. `ema` > 0 validates and keeps the moving
average of each network's weights rather than the weights themselves.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from monoavoid.features import check_history, check_policy_inputs, stacked_features, with_track_edges
from monoavoid.registry import DEPTH_TRAINED_ON, registered_name
from monoavoid.safety.data import (
    BACKFILL_SCRIPT,
    SOURCE_SHIFT,
    CollisionData,
    check_track_width,
    load_collision_data,
)
from monoavoid.safety.metrics import natural_balance, paper_protocol
from monoavoid.safety.network import AnyCollisionNet, CollisionEnsemble, CollisionNet
from monoavoid.weights_io import (
    atomic_write_text,
    changed_settings,
    git_revision,
    load_tensors,
    optimizer_tensors,
    read_json,
    restore_optimizer,
    save_tensors,
)

log = logging.getLogger(__name__)


SELECT_BY = {"protocol_f1": "val_protocol_f1", "average_precision": "val_ap"}


@dataclass(frozen=True)
class TrainCollisionConfig:
    data: tuple[str, ...] = ("data/collision_rl",)
    train_only: tuple[str, ...] = ()
    """Extra folders used for training only (e.g. straight-line flights beside the RL pilot's own data);
    validation always comes from episodes of `data`."""
    out_dir: str = "runs/collision_rl"
    batches: int = 20_000
    batch_size: int = 64
    positive_fraction: float = 0.25
    lr: float = 1e-3
    weight_decay: float = 1e-5
    val_fraction: float = 0.15
    """Fraction of episodes (by course seed) held out for validation."""
    eval_every: int = 1_000
    seed: int = 0
    select_by: str = "protocol_f1"
    """Which validation figure keeps the best checkpoint: "protocol_f1" (the paper's balanced batches, the figure
    Table 5 reports; it favours recall at the 0.5 threshold) or "average_precision" (ranking on every frame)."""
    history: tuple[int, ...] = ()
    """Earlier frames the network also reads, in steps before the current one (features.py, "Earlier frames");
    () is the paper's single-frame network."""
    members: int = 1
    """1: one network. More: an ensemble of that many, initialised and batched with seeds seed, seed+1, ... and
    validated on the one split of `seed`; their probabilities are averaged (network.CollisionEnsemble)."""
    ema: float = 0.0
    """0: validate and keep the network as trained. In (0, 1): validate and keep an exponential moving average of
    its weights instead (Polyak averaging: after every batch, average <- ema * average + (1 - ema) * weights).
    The trained weights swing from one validation to the next (protocol F1 0.90-0.97 late in training); their
    average does not (docs/safety.md)."""
    counterfactual: bool = False
    """Label censored steps (hand-overs) by the counterfactual flights stored in the data (collect-collision
    --system S --counterfactual), the others by what happened."""
    labels: str = "collision"
    """What a positive step warns of: "collision" (the paper's) or "failure" (a collision or out of bounds within
    the horizon: the safety layer's, issue 19)."""
    inputs: str = "paper"
    """What each frame holds: "paper" (the 160-vector) or "track" (and the distance to either track edge, as the
    course-family policy reads: on a course of another width, where leaving it begins)."""
    notes: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 0 <= self.ema < 1:
            raise ValueError(f"ema must lie in [0, 1) (0 turns weight averaging off; 0.999 is typical), got {self.ema}")
        if self.members < 1:
            raise ValueError(f"members must be >= 1, got {self.members}")
        if not 0 < self.positive_fraction < 1:
            raise ValueError(f"positive_fraction must lie in (0, 1), got {self.positive_fraction}")
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"val_fraction must lie in (0, 1), got {self.val_fraction}")
        if self.batches < 1 or self.batch_size < 4:
            raise ValueError("batches must be >= 1 and batch_size >= 4")
        object.__setattr__(self, "history", check_history(self.history))
        if self.labels not in ("collision", "failure"):
            raise ValueError(f"labels must be 'collision' or 'failure', got {self.labels!r}")
        if self.counterfactual and self.labels != "failure":
            raise ValueError("counterfactual labels are failure labels: use them with labels='failure' "
                             "(train-collision --labels failure --counterfactual)")
        check_policy_inputs(self.inputs)
        if self.select_by not in SELECT_BY:
            raise ValueError(f"select_by must be one of {', '.join(SELECT_BY)}, got {self.select_by!r}")


def split_by_episode(data: CollisionData, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Boolean train and validation masks over frames; whole episodes go to one side."""
    seeds = np.array(sorted(data.outcomes))
    rng = np.random.default_rng(seed)
    val_seeds = rng.choice(seeds, max(1, round(val_fraction * len(seeds))), replace=False)
    val = np.isin(data.episode, val_seeds)
    return ~val, val


FINAL_BIAS = "head.6.bias"
"""The last layer's bias in a CollisionNet's state dict: (no collision, collision) logits."""


def network_inputs(net: AnyCollisionNet, data: CollisionData) -> np.ndarray:
    """The frames of `data` as `net` reads them: with the track's edges for inputs "track", and its earlier
    frames stacked on (none for the paper's net)."""
    frames = data.features
    if net.inputs == "track":
        if np.isnan(data.track_half_width).any():
            raise ValueError("a predictor reading the track's edges (inputs 'track') needs each step's track half "
                             "width, which collections from before it was kept lack; collect the data anew "
                             f"(monoavoid collect-collision ... --out NEW_FOLDER), add it with {BACKFILL_SCRIPT}, "
                             "or use a predictor with inputs 'paper'")
        frames = with_track_edges(frames, data.track_half_width)
    return stacked_features(frames, data.step, net.history)


def predict(net: AnyCollisionNet, features: np.ndarray, actions: np.ndarray, batch: int = 8192) -> np.ndarray:
    """P(collision) per frame; `features` as `network_inputs` gives them."""
    net.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(features), batch):
            out.append(net.collision_probability(torch.from_numpy(features[i:i + batch]),
                                                 torch.from_numpy(actions[i:i + batch])).numpy())
    net.train()
    return np.concatenate(out) if out else np.zeros(0, np.float32)


def train_collision(config: TrainCollisionConfig, progress: Callable[[str], None] | None = None) -> dict:
    """Train the predictor (or, with `members` > 1, an ensemble) under `config.out_dir`; returns the summary."""
    if config.inputs == "track":
        check_track_width((*config.data, *config.train_only))
    split = _split(config, load_collision_data(*config.data, *config.train_only, labels=config.labels,
                                                counterfactual=config.counterfactual))
    if config.members == 1:
        return _train_member(config, split, Path(config.out_dir), config.seed, progress)
    return _train_ensemble(config, split, progress)


Split = tuple[CollisionData, CollisionData, dict]
"""Training frames, validation frames and their sizes (`_split`), shared by every member of an ensemble."""


def _split(config: TrainCollisionConfig, data: CollisionData) -> Split:
    """Training and validation frames (validation: whole episodes of `data`, never of `train_only`) and sizes.
    No frame of a validation course trains, whichever folder flew it (folders may share course seeds)."""
    own = data.episode < (len(config.data) << SOURCE_SHIFT)  # episodes of `data`, not of `train_only`
    _, val_mask = split_by_episode(data.subset(own), config.val_fraction, config.seed)
    val = data.subset(own).subset(val_mask)
    course = data.episode & ((1 << SOURCE_SHIFT) - 1)  # the course seed, without the folder's index
    on_val_course = np.isin(course, np.unique(val.episode & ((1 << SOURCE_SHIFT) - 1)))
    train = data.subset(~on_val_course)
    shared = int((on_val_course & ~np.isin(data.episode, val.episode) & data.known).sum())
    train_pos, val_pos = int((train.labels & train.known).sum()), int((val.labels & val.known).sum())
    if not train_pos or not val_pos:
        raise ValueError(f"{', '.join(config.data)}: {train_pos} positive training frames and "
                         f"{val_pos} positive validation frames; collect more episodes (or a pilot "
                         "that collides more)")
    # Frames of unknown label (censored steps the collector left unlabelled) are counted apart: never trained on.
    sizes = {"frames": int(data.known.sum()), "positive_frames": int((data.labels & data.known).sum()),
             "episodes": data.episodes, "train_frames": int(train.known.sum()), "train_positive_frames": train_pos,
             "val_frames": int(val.known.sum()), "val_positive_frames": val_pos, "val_episodes": val.episodes,
             "unlabelled_frames": int((~data.known).sum()), "frames_sharing_a_validation_course": shared}
    return train, val, sizes


def _validation_entry(p: np.ndarray, val: CollisionData, seed: int) -> dict:
    """Validation figures of the probabilities `p` of every frame of `val`, on the frames of known label."""
    p, labels = p[val.known], val.labels[val.known]
    natural = natural_balance(p, labels)
    protocol = paper_protocol(p, labels, batches=2_000, seed=seed)
    return {"val_loss": natural["cross_entropy"], "val_ap": natural["average_precision"],
            "val_auroc": natural["auroc"], "val_recall": natural["recall"], "val_precision": natural["precision"],
            "val_protocol_f1": protocol["f1"], "val_protocol_recall": protocol["recall"]}


def _train_ensemble(config: TrainCollisionConfig, split: Split, progress: Callable[[str], None] | None) -> dict:
    """Members k = 0..members-1 in OUT/member_k, initialised and batched with seed + k, all on the one validation
    split of `seed`; OUT/best.safetensors holds every member's best network. A finished member is not retrained."""
    out = Path(config.out_dir)
    summaries = []
    for k in range(config.members):
        if progress:
            progress(f"ensemble member {k + 1} of {config.members} (seed {config.seed + k})")
        summaries.append(_train_member(config, split, out / f"member_{k}", config.seed + k, progress))
    ensemble = CollisionEnsemble(config.members, config.history, config.inputs)
    for k, member in enumerate(ensemble.members):
        tensors, _ = load_tensors(out / f"member_{k}" / "best.safetensors", f"monoavoid train-collision --out {out}")
        member.load_state_dict(tensors)
    _, val, sizes = split
    # Optimistic: each member's checkpoint was kept on this same validation set.
    entry = _validation_entry(predict(ensemble, network_inputs(ensemble, val), val.actions), val, config.seed)
    member_validation = [next(h for h in s["history"] if h["batches"] == s["best_batches"]) for s in summaries]
    save_tensors(out / "best.safetensors", ensemble.state_dict(), {
        "config": asdict(config), "history": list(config.history), "inputs": config.inputs,
        "members": config.members, "data": sizes,
        "validation": entry, "member_validation": member_validation, "git_revision": git_revision()})
    if progress:
        progress(f"ensemble of {config.members}: val AP {entry['val_ap']:.3f}, "
                 f"protocol F1 {entry['val_protocol_f1']:.3f}")
    summary = {"config": asdict(config), "data": sizes, "batches": config.batches,
               "wall_s": sum(s["wall_s"] for s in summaries), "best_score": entry[SELECT_BY[config.select_by]],
               "best_batches": [s["best_batches"] for s in summaries], "validation": entry,
               "member_summaries": summaries, "git_revision": git_revision()}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    return summary


RESUMABLE_CHANGES = ("batches", "eval_every", "members", "out_dir", "notes")
"""Settings a resumed run may change: how long it trains, how often it is evaluated, how many members, where it
lives."""


def _check_same_settings(saved: dict, config: TrainCollisionConfig, out: Path) -> None:
    """ValueError naming the settings in which `config` differs from the checkpoint's (a resumed network, or an
    ensemble member reused as finished, must have been trained with the settings the sidecar will record)."""
    current, defaults = asdict(config), asdict(TrainCollisionConfig())
    changed = changed_settings(saved, current, may_change=RESUMABLE_CHANGES, defaults=defaults)
    if changed:
        details = ", ".join(f"{k}: {saved.get(k, defaults[k])!r} -> {current[k]!r}" for k in changed)
        raise ValueError(f"{out} holds a run trained with other settings ({details}); resume it with the same "
                         "settings or train into a new --out")


def _train_member(config: TrainCollisionConfig, split: Split, out: Path, seed: int,
                  progress: Callable[[str], None] | None) -> dict:
    """One network in `out`: initialised and batched with `seed`, validated on the split of `config.seed`."""
    from torch.utils.tensorboard import SummaryWriter

    torch.manual_seed(seed)
    out.mkdir(parents=True, exist_ok=True)
    train, val, sizes = split
    pos, neg = np.flatnonzero(train.labels & train.known), np.flatnonzero(~train.labels & train.known)
    log.info("data: %s", sizes)
    net = CollisionNet(history=config.history, inputs=config.inputs)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    # What is validated and kept: the network itself, or the moving average of its weights (config.ema).
    kept = copy.deepcopy(net) if config.ema else net
    state: dict[str, Any] = {"batches": 0, "wall_s": 0.0, "best_score": -1.0, "best_batches": 0, "history": []}
    checkpoint = out / "checkpoint.safetensors"
    if checkpoint.exists():
        tensors, meta = load_tensors(checkpoint, f"monoavoid train-collision --out {out}")
        _check_same_settings(meta.get("config", {}), config, out)
        net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        if config.ema:
            kept.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("ema.")})
        restore_optimizer(optimizer, tensors, meta["optimizer"])
        state = meta["state"]
        state.setdefault("best_score", state.pop("best_ap", -1.0))  # checkpoints from before select_by
        log.info("resumed at batch %d", state["batches"])
    rng = np.random.default_rng([seed, state["batches"]])
    if "sampler_state" in state:  # the batch sampler where the checkpoint left it: a resume is bit-identical
        rng.bit_generator.state = state["sampler_state"]
    n_pos = max(1, round(config.batch_size * config.positive_fraction))
    n_neg = config.batch_size - n_pos
    features, actions = torch.from_numpy(network_inputs(net, train)), torch.from_numpy(train.actions)
    val_features = network_inputs(net, val)
    targets = torch.from_numpy(train.labels.astype(np.int64))
    loss_fn = torch.nn.CrossEntropyLoss()
    writer = SummaryWriter(str(out / "tensorboard"))
    start = time.perf_counter()
    while state["batches"] < config.batches:
        idx = torch.from_numpy(np.concatenate([rng.choice(pos, n_pos), rng.choice(neg, n_neg)]))
        batch_features, batch_actions = features[idx], actions[idx]
        loss = loss_fn(net(batch_features, batch_actions), targets[idx])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if config.ema:
            with torch.no_grad():
                for average, weight in zip(kept.parameters(), net.parameters(), strict=True):
                    average.lerp_(weight, 1 - config.ema)
        state["batches"] += 1
        if state["batches"] % 100 == 0:
            writer.add_scalar("train/loss", loss.item(), state["batches"])
        if state["batches"] % config.eval_every == 0 or state["batches"] == config.batches:
            entry = {"batches": state["batches"],
                     **_validation_entry(predict(kept, val_features, val.actions), val, config.seed)}
            state["history"].append(entry)
            for key, value in entry.items():
                if key != "batches":
                    writer.add_scalar(f"val/{key[4:]}", value, state["batches"])
            state["wall_s"] += time.perf_counter() - start
            start = time.perf_counter()
            if entry[SELECT_BY[config.select_by]] > state["best_score"]:
                state["best_score"] = entry[SELECT_BY[config.select_by]]
                state["best_batches"] = state["batches"]
                save_tensors(out / "best.safetensors", kept.state_dict(), {
                    "config": asdict(config), "history": list(config.history), "inputs": config.inputs,
                    "seed": seed, "data": sizes,
                    "validation": entry,
                    "git_revision": git_revision()})
            opt_tensors, opt_meta = optimizer_tensors(optimizer)
            state["sampler_state"] = rng.bit_generator.state
            averaged = {f"ema.{k}": v for k, v in kept.state_dict().items()} if config.ema else {}
            save_tensors(checkpoint,
                         {**{f"net.{k}": v for k, v in net.state_dict().items()}, **averaged, **opt_tensors},
                         {"config": asdict(config), "optimizer": opt_meta, "state": state})
            message = (f"batch {state['batches']}: val loss {entry['val_loss']:.4f}, AP {entry['val_ap']:.3f}, "
                       f"recall {entry['val_recall']:.3f}, protocol F1 {entry['val_protocol_f1']:.3f}")
            log.info(message)
            if progress:
                progress(message)
    writer.close()
    summary = {"config": asdict(config), "seed": seed, "data": sizes,
               **{k: state[k] for k in ("batches", "wall_s", "best_score", "best_batches")},
               "history": state["history"], "git_revision": git_revision()}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    return summary


def export_collision_weights(run_dir: str | Path, dest: str | Path, evaluation: dict | None = None,
                             alarm_at: float | None = None) -> Path:
    """Copy a run's best network to `dest` (.safetensors) with a sidecar: training config, data sizes,
    validation figures, wall-clock and (when given) the fresh-seed evaluation.

    `alarm_at` T folds a threshold chosen in closed loop into the network: its last layer's collision logit is
    lowered by logit(T), so the exported P(collision) is 0.5 exactly where the trained network's was T, and a
    hybrid at its default threshold (0.5) alarms where the trained network at T did. (Trained on batches a
    quarter positive, the network overstates a rare failure; the fold moves it towards the natural odds.)"""
    run_dir = Path(run_dir)
    tensors, sidecar = load_tensors(run_dir / "best.safetensors", f"monoavoid train-collision --out {run_dir}")
    if alarm_at is not None:
        if not 0 < alarm_at < 1:
            raise ValueError(f"alarm_at must lie in (0, 1), got {alarm_at}")
        if "members" in sidecar:
            raise ValueError("alarm_at folds a threshold into one network's last layer; an ensemble averages "
                             "probabilities, which a shift of each member's logit does not move alike")
        bias = tensors[FINAL_BIAS].clone()
        bias[1] -= math.log(alarm_at / (1 - alarm_at))
        tensors = {**tensors, FINAL_BIAS: bias}
        sidecar["alarm_at"] = alarm_at
    summary_path = run_dir / "summary.json"
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
        sidecar.update(wall_s=summary["wall_s"], batches_trained=summary["batches"],
                       best_batches=summary["best_batches"])
    if evaluation is not None:
        sidecar["evaluation"] = evaluation
    config = sidecar.get("config", {})
    trained_on = depth_of_data([*config.get("data", []), *config.get("train_only", [])])
    if trained_on is not None:
        sidecar.setdefault(DEPTH_TRAINED_ON, trained_on)
    return save_tensors(dest, tensors, sidecar)


def depth_of_data(folders: list[str]) -> str | None:
    """The depth CNN every one of `folders` (collect-collision outputs) was collected on, as a registered name
    where the file is a registered one (by the digest the manifest keeps: the path may be another machine's);
    None where it was not named (the collector's default of its day), for true depth, or where the folders
    disagree or have no manifest."""
    names = set()
    for folder in folders:
        manifest = Path(folder) / "manifest.json"
        if not manifest.is_file():
            return None
        saved = read_json(manifest, "restore it, or collect the folder again")
        config = saved.get("config", {})
        if config.get("depth") != "estimated" or not config.get("depth_weights"):
            return None
        names.add(registered_name(config["depth_weights"], (saved.get("weights_sha256") or {}).get("depth")))
    return names.pop() if len(names) == 1 else None
