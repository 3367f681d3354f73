"""`monoavoid train-safety`: the safety layer trained where it is used (issue 19), in rounds.

Round 0 is the predictor trained on the open-loop data (the nominal pilot flying alone; default: the shipped
one). Round k flies the hybrid with round k-1's predictor on fresh training seeds (`collect-collision --system
S --counterfactual`), aggregates that with every earlier round's data and the open-loop data (DAgger-style),
and trains a new predictor on failures (collision or out of bounds within the horizon), counterfactual labels
where a hand-over censored the real outcome. Every round's predictor is then flown in closed loop on validation
courses (seeds 7,000,000+: never Table 6's 10,000+, never a training seed) and the round is chosen by the rule
written down before any test course is flown (`CHOICE_RULE`), never by open-loop F1. Every step resumes from what
it wrote (the collector's shards, the trainer's checkpoints, the evaluation's CSV); `OUT/rounds.json` holds the
figures of every round and the choice.

The hybrid that collects and validates flies with the options given (`HYBRID_OPTIONS`: expert, A* and its
back-ups, threshold, hand-back cap; default: the system's defaults), so the predictor learns the hybrid it will
guard; a predictor is for the hybrid flown that way.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from monoavoid.registry import DEFAULT_POLICY, weights_path
from monoavoid.safety.data import check_track_width
from monoavoid.safety.training import TrainCollisionConfig, train_collision
from monoavoid.system.collect_collision import HYBRIDS, MANIFEST, CollectCollisionConfig, collect_collision
from monoavoid.system.evaluation import EvaluateConfig, evaluate
from monoavoid.system.systems import HybridOptions, SystemConfig, predictor_for
from monoavoid.system.workers import check_backend
from monoavoid.weights_io import atomic_write_text, file_digest, git_revision, load_tensors, read_json

CHOICE_RULE = ("the round with the highest closed-loop validation completion; on a tie the lower collision rate, "
               "then the earlier round")
TRAINING_SEED = 20_000_000
"""Round k's flights start at TRAINING_SEED + (k - 1) * episodes: seeds no other collection, table or suite uses."""
VALIDATION_SEED = 7_000_000
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SafetyRoundsConfig(HybridOptions):
    """How the hybrid flies (`HybridOptions`): the rounds collect and validate with the hybrid the predictor will
    guard."""

    system: str = "hybrid-expert"
    rounds: int = 2
    episodes: int = 1000
    """Hybrid flights collected per round."""
    val_episodes: int = 200
    """Closed-loop validation courses per round (seeds VALIDATION_SEED + i)."""
    open_loop_data: tuple[str, ...] = ("data/collision_rl",)
    """Round 0's data: the nominal pilot flying alone (`collect-collision --pilot rl`)."""
    initial_weights: str | None = None
    """Round 0's predictor (default: the one trained beside the nominal pilot, `registry.default_predictor`)."""
    policy_weights: str | None = None
    """The nominal RL pilot the hybrid guards (name or path; default: the shipped one). The rounds' flights and
    validations fly it: a predictor is for the pilot it was trained beside."""
    depth: str = "estimated"
    depth_weights: str | None = None
    """The depth CNN the rounds' flights and validations see through (default: the system's, `depth_weights_for`)."""
    course: str = "paper"
    counterfactual: bool = True
    label_every: int = 1
    """Of each activation's contingency-flown steps, a counterfactual label on every k-th only (collect-collision
    --label-every; the steps before the hand-over are labelled anyway)."""
    batches: int = 20_000
    select_by: str = "protocol_f1"
    """The open-loop figure that keeps each round's checkpoint (TrainCollisionConfig.select_by): the paper
    protocol's F1 on balanced batches, or average precision on the natural class balance. Either keeps a
    checkpoint; the rounds are still chosen among by closed loop."""
    history: tuple[int, ...] = ()
    ema: float = 0.0
    inputs: str = "paper"
    """What the rounds' predictors read: the paper's 160-vector, or "track" (+ the distances to the track's
    edges; round 0's data must then hold the track's width)."""
    out_dir: str = "runs/safety"
    seed: int = TRAINING_SEED
    """First course seed of round 1's flights (a course seed: the trainer's split and initialisation seed is
    TrainCollisionConfig.seed, left at 0)."""
    val_seed: int = VALIDATION_SEED
    """First closed-loop validation course seed."""
    workers: int = 2
    backend: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        check_backend(self.backend, self.address)
        if self.system not in HYBRIDS:
            raise ValueError(f"system must be one of {', '.join(HYBRIDS)}, got {self.system!r}")
        _hybrid(self)  # the hybrid's options are checked now, not hours in
        if self.depth_weights is not None and self.depth == "true":
            raise ValueError("depth_weights (--depth-weights) sets the depth CNN; with depth 'true' nothing reads it")
        if self.policy_weights is not None and SystemConfig(system=self.system).nominal != "rl":
            raise ValueError(f"policy_weights sets the RL pilot; {self.system} flies none (leave it out)")
        if self.rounds < 0 or self.episodes < 1 or self.val_episodes < 1 or self.batches < 1:
            raise ValueError("rounds must be >= 0 and episodes, val_episodes and batches >= 1")
        if self.label_every < 1 or (self.label_every > 1 and not self.counterfactual):
            raise ValueError(f"label_every must be >= 1 and needs counterfactual labels, got {self.label_every}")
        # The training settings are checked now, not when round 1's training starts hours in.
        trainer = _training_config(self, (), "")
        object.__setattr__(self, "history", trainer.history)


def _hybrid(config: SafetyRoundsConfig, weights: str | None = None) -> SystemConfig:
    """The hybrid the rounds fly, guarded by `weights`."""
    return SystemConfig(system=config.system, depth=config.depth, depth_weights=config.depth_weights,
                        policy_weights=config.policy_weights, collision_weights=weights, course=config.course,
                        shield="off", **config.hybrid_options())  # its data labels no shield steps (closed_loop)


def _training_config(config: SafetyRoundsConfig, data: tuple[str, ...], out_dir: str) -> TrainCollisionConfig:
    """A round's predictor training on `data` (failure labels, counterfactual ones unless observed only)."""
    return TrainCollisionConfig(data=data, out_dir=out_dir, batches=config.batches,
                                eval_every=min(1_000, config.batches), history=config.history, ema=config.ema,
                                select_by=config.select_by,
                                inputs=config.inputs,
                                labels="failure", counterfactual=config.counterfactual)


def _validate(config: SafetyRoundsConfig, weights: str, name: str) -> dict:
    out = Path(config.out_dir) / "validation"
    summary = evaluate(EvaluateConfig(system=_hybrid(config, weights), episodes=config.val_episodes,
                                      seed=config.val_seed, workers=config.workers, csv_path=str(out / f"{name}.csv"),
                                      backend=config.backend, address=config.address), out / f"{name}.json")
    return {k: summary[k] for k in ("completion_rate", "collision_rate", "out_of_bounds_rate", "timeout_rate",
                                    "completion_rate_se", "episode_length_mean")}


def check_open_loop_pilot(config: SafetyRoundsConfig) -> None:
    """Round 0's data must be the flights of the pilot the rounds guard: a folder of another policy (the
    paper-course `policy`'s `data/collision_rl` beside `policy_mix`'s rounds) is refused, naming it."""
    nominal = SystemConfig(system=config.system).nominal
    policy = weights_path(config.policy_weights or DEFAULT_POLICY[config.depth]) if nominal == "rl" else None
    wanted = file_digest(policy) if policy is not None else None
    for folder in config.open_loop_data:
        manifest = Path(folder) / MANIFEST
        if not manifest.is_file():
            continue  # the trainer names a folder without data
        saved = read_json(manifest, "restore it, or collect the folder again")
        pilot = saved.get("config", {}).get("pilot")
        if pilot is not None and pilot != nominal:
            raise ValueError(f"{folder} holds the {pilot} pilot's flights; {config.system}'s nominal pilot is "
                             f"{nominal}: pass --open-loop-data folders of `collect-collision --pilot {nominal}`")
        flown = saved.get("weights_sha256", {}).get("policy")
        if policy is not None and flown and flown != wanted:
            raise ValueError(f"{folder} holds flights of another RL pilot ({saved['config'].get('policy_weights')}) "
                             f"than the one the rounds guard ({policy}): collect round 0's data with "
                             f"`collect-collision --pilot rl --policy-weights {config.policy_weights or policy.stem}`, "
                             "or pass --policy-weights naming the pilot that flew it")


def _reads(weights: str) -> dict:
    """What a predictor reads (its sidecar's inputs and history), for rounds.json."""
    _, sidecar = load_tensors(weights, "monoavoid train-collision")
    return {"inputs": sidecar.get("inputs", "paper"), "history": list(sidecar.get("history", ()))}


def choose(rounds: list[dict]) -> int:
    """`CHOICE_RULE` over the rounds' closed-loop validation figures."""
    return min(range(len(rounds)), key=lambda k: (-rounds[k]["validation"]["completion_rate"],
                                                  rounds[k]["validation"]["collision_rate"], k))


def train_safety(config: SafetyRoundsConfig, progress: Callable[[str], None] | None = None) -> dict:
    """Run (or resume) rounds 0..K; write OUT/rounds.json after each; return it."""
    check_open_loop_pilot(config)  # refused now, not when round 1's training starts hours in
    if config.inputs == "track":
        check_track_width(config.open_loop_data)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    weights = str(weights_path(config.initial_weights or predictor_for(_hybrid(config))))
    report: dict = {"config": asdict(config), "choice_rule": CHOICE_RULE, "git_revision": git_revision(),
                    "rounds": []}

    def say(message: str) -> None:
        if progress:
            progress(message)

    reads = _reads(weights)
    if reads != {"inputs": config.inputs, "history": list(config.history)}:
        log.warning("round 0's predictor %s reads %s, not the rounds' %s (pass --initial-weights to choose it)",
                    weights, reads, {"inputs": config.inputs, "history": list(config.history)})
    say(f"round 0: {weights}, closed-loop validation on {config.val_episodes} courses")
    report["rounds"].append({"round": 0, "weights": weights, **reads, "data": list(config.open_loop_data),
                             "validation": _validate(config, weights, "round0")})
    atomic_write_text(out / "rounds.json", json.dumps(report, indent=2))
    data = list(config.open_loop_data)
    for k in range(1, config.rounds + 1):
        folder = out / f"data_round{k}"
        say(f"round {k}: {config.system} with {weights} flies {config.episodes} courses into {folder}")
        collected = collect_collision(CollectCollisionConfig(
            hybrid=config.system, policy_weights=config.policy_weights, collision_weights=weights,
            counterfactual=config.counterfactual,
            label_every=config.label_every, episodes=config.episodes, seed=config.seed + (k - 1) * config.episodes,
            out_dir=str(folder),
            depth=config.depth, depth_weights=config.depth_weights, course=config.course, workers=config.workers,
            backend=config.backend,
            address=config.address, **config.hybrid_options()))
        data.append(str(folder))
        run = out / f"train_round{k}"
        say(f"round {k}: training on {len(data)} folders into {run}")
        summary = train_collision(_training_config(config, tuple(data), str(run)))
        weights = str(run / "best.safetensors")
        say(f"round {k}: closed-loop validation of {weights}")
        report["rounds"].append({"round": k, "weights": weights, **_reads(weights), "data": list(data),
                                 "collected": collected,
                                 "open_loop_best_score": summary.get("best_score"),
                                 "validation": _validate(config, weights, f"round{k}")})
        atomic_write_text(out / "rounds.json", json.dumps(report, indent=2))
    report["chosen_round"] = choose(report["rounds"])
    atomic_write_text(out / "rounds.json", json.dumps(report, indent=2))
    return report
