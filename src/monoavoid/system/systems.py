"""`make_system`: the one builder of an env and the pilot that flies it, for every system by name.

Every system is a pilot over the velocity env. `depth="estimated"` wraps the env with the depth CNN and points
every depth reader (policy, predictor, contingency, trigger) at `depth_estimate`; `depth="true"` reads the true
map. The CLI, evaluation workers, data collectors, the demo and the tests all build through here.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields, replace
from typing import Any

from monoavoid.contingency.astar import AStarPlanner
from monoavoid.contingency.expert import VARIANTS, canonical_expert, make_expert
from monoavoid.contingency.trigger import CorridorTrigger
from monoavoid.registry import DEFAULT_DEPTH, DEFAULT_DEPTH_BY_SYSTEM, DEFAULT_POLICY, default_predictor, weights_path
from monoavoid.sim.config import EnvConfig
from monoavoid.sim.courses import load_course
from monoavoid.sim.env import StreetCourseEnv
from monoavoid.sim.pilots import DepthDodgePilot, StraightPilot
from monoavoid.sim.rollout import Pilot
from monoavoid.sim.wrappers import depth_key
from monoavoid.system.hybrid import SHIELDS, HybridPilot
from monoavoid.weights_io import read_json

log = logging.getLogger(__name__)

SYSTEMS = ("straight", "dodge", "expert-only", "astar-only", "rl", "hybrid-expert", "hybrid-astar")
"""straight: 3 m/s ahead; dodge: a scripted depth-map dodger; expert-only / astar-only: the straight pilot
guarded by the predictor, with the expert or A* as contingency; rl: the Rainbow policy alone; hybrid-expert /
hybrid-astar: the Rainbow policy guarded by the predictor (the paper's systems)."""
TRIGGERS = ("learned", "corridor")
DEPTHS = ("estimated", "true")
EXPERTS = VARIANTS  # each takes +changes being measured (contingency.expert.CHANGES)
ASTARS = ("paper", "improved")


DEFAULT_SHIELD = {"hybrid-expert": "first"}
"""The shield each system flies unless told (`SystemConfig.shield`): hybrid-expert's since 2026-12-22, chosen on
validation courses and tested on the suite's by a rule written first (docs/safety.md, "A shield before the
expert"); the others fly none."""


@dataclass(frozen=True)
class HybridOptions:
    """How a hybrid flies, weights apart (SystemConfig's fields of the same names and defaults): the safety
    layer's data and validation configs carry them, to fly the hybrid their predictor will guard."""

    expert: str = "remembering"
    astar: str = "paper"
    astar_backups: int = 0
    threshold: float = 0.5
    handback_cap: int | None = None

    def hybrid_options(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in HYBRID_OPTIONS}


HYBRID_OPTIONS = tuple(f.name for f in fields(HybridOptions))


@dataclass(frozen=True)
class SystemConfig:
    system: str = "hybrid-expert"
    """One of SYSTEMS."""
    depth: str = "estimated"
    """"estimated" (the depth CNN's, the paper's system) or "true" (the env's depth)."""
    expert: str = "remembering"
    """"paper" (Algorithm 1), "improved" (corridor-clearing) or "remembering" (and never sidestepping into an
    obstacle seen earlier beside it, nor turning round across one at the track's edge: the default since it was
    chosen beside policy_mix, docs/contingency.md); a variant takes +changes (`contingency.expert.CHANGES`)."""
    astar: str = "paper"
    """"paper" (Procedures A-D on the current frame) or "improved" (squares of earlier frames kept by dead
    reckoning, so a car beside the drone stays on the map)."""
    astar_backups: int = 0
    """A* only: 1 m back-ups tried at the original heading before the appendix's turns when no path is found
    (`contingency.astar.attempts_with_backups`; 0: the appendix's rules)."""
    trigger: str = "learned"
    """"learned": the collision predictor (trained on the nominal pilot's flights: RL or straight line);
    "corridor": the geometric stand-in (obstacle in the drone's corridor nearer than `trigger_range_m`)."""
    trigger_range_m: float = 8.0
    threshold: float = 0.5
    """P(collision) above which the contingency takes over."""
    depth_weights: str | None = None
    """Depth CNN weights (name or path; default: the one the RL pilot was trained on, else the registry's default
    for the system, `depth_mix` for expert-only and `depth` for the others: `depth_weights_for`)."""
    policy_weights: str | None = None
    """Rainbow weights for `rl` and the hybrids (name or path; default: the shipped policy for the depth mode)."""
    collision_weights: str | None = None
    """Collision predictor weights (name or path; default: the one trained beside the nominal pilot and this
    system, named by the policy's sidecar: `predictor_for`)."""
    course: str = "paper"
    """The course flown: a shipped course name (`monoavoid.list_courses()`) or a .toml course file."""
    handback_cap: int | None = None
    """Hybrids: after this many hand-backs in a row on which the predictor alarmed (each starting the contingency
    again at once), the nominal pilot flies 10 steps unchecked; None: uncapped (`HybridPilot`)."""
    shield: str | None = None
    """None: the system's default (`DEFAULT_SHIELD`: "first" for hybrid-expert with the learned trigger since
    2026-12-22, chosen by docs/safety.md's rule; "off" for the others). Hybrids with the learned trigger: at an
    alarm, "first" flies the paper action the predictor rates safest for one step if it does not alarm (else the
    contingency takes over), "only" flies it in any case and hands over only where no rating is finite, "steer"
    is "first" choosing among left, forward and right (never reverse); "off": every alarm hands over (the paper's
    switch; `HybridPilot`)."""

    def __post_init__(self) -> None:
        if self.system not in SYSTEMS:
            raise ValueError(f"unknown system {self.system!r}; choose one of {', '.join(SYSTEMS)}")
        if self.depth not in DEPTHS:
            raise ValueError(f"depth must be 'estimated' or 'true', got {self.depth!r}")
        # A variant of EXPERTS with optional +changes (names what is wrong), in one spelling: the same expert is
        # the same setting for resume, reuse and the flags-that-change-nothing check, from the CLI or Python.
        object.__setattr__(self, "expert", canonical_expert(self.expert))
        if self.astar not in ASTARS:
            raise ValueError(f"astar must be 'paper' or 'improved', got {self.astar!r}")
        if self.trigger not in TRIGGERS:
            raise ValueError(f"trigger must be one of {', '.join(TRIGGERS)}, got {self.trigger!r}")
        if not 0.0 <= self.threshold <= 1.0:  # also refuses NaN
            raise ValueError(f"threshold must lie in [0, 1], got {self.threshold}")
        if not self.trigger_range_m > 0:
            raise ValueError(f"trigger_range_m must be > 0 m, got {self.trigger_range_m}")
        if self.astar_backups < 0:
            raise ValueError(f"astar_backups must be >= 0, got {self.astar_backups}")
        if self.astar_backups and self.system not in ("hybrid-astar", "astar-only"):
            raise ValueError(f"astar_backups (--astar-backups) is for the A* systems (hybrid-astar, astar-only); "
                             f"{self.system} flies no A*")
        if self.handback_cap is not None and self.handback_cap < 1:
            raise ValueError(f"handback_cap must be >= 1 (or None: uncapped), got {self.handback_cap}")
        if self.handback_cap is not None and self.system in ("straight", "dodge", "rl"):
            raise ValueError(f"handback_cap (--handback-cap) is for the systems that hand over (hybrid-expert, "
                             f"hybrid-astar, expert-only, astar-only); {self.system} never hands back")
        if self.shield is None:
            object.__setattr__(self, "shield", default_shield(self.system, self.trigger))
        if self.shield not in SHIELDS:
            raise ValueError(f"shield must be one of {', '.join(SHIELDS)}, got {self.shield!r}")
        if self.shield != "off" and self.system in ("straight", "dodge", "rl"):
            raise ValueError(f"shield (--shield) is for the systems with a predictor (hybrid-expert, hybrid-astar, "
                             f"expert-only, astar-only); {self.system} flies alone")
        if self.shield != "off" and self.trigger == "corridor":
            raise ValueError("shield (--shield) asks the learned predictor to rate every action; the corridor "
                             "trigger rates none: use --trigger learned, or --shield off")

    @property
    def nominal(self) -> str:
        """The pilot the system is built around: "rl" or "straight" (whose flights its predictor learned from)."""
        return "rl" if self.system in ("rl", "hybrid-expert", "hybrid-astar") else "straight"


def default_shield(system: str, trigger: str = "learned") -> str:
    """The shield `system` flies unless told: `DEFAULT_SHIELD`'s, and "off" with the corridor trigger (which rates
    no action)."""
    return DEFAULT_SHIELD.get(system, "off") if trigger == "learned" else "off"


RECORDED_SINCE = {"expert": "improved", "shield": "off"}
"""Settings whose default has changed, with the value that flew an evaluation or collection that did not record
them (the expert default was "improved" until 2026-12-18, hybrid-expert's shield "off" until 2026-12-22): a
resume compares a missing setting as this, not as today's default."""


def unused_settings(system: str, trigger: str = "learned") -> set[str]:
    """The SystemConfig fields that `system` never reads: a resume does not compare them (an rl evaluation
    recorded the expert default of its day; it flew no expert). `ignored_settings` words the same knowledge as
    messages for the flags a user may set (a test keeps the two in step)."""
    unused: set[str] = set()
    if system in ("rl", "straight", "dodge"):
        unused |= {"expert", "astar", "astar_backups", "threshold", "collision_weights", "handback_cap", "trigger",
                   "trigger_range_m", "shield"}
    if system in ("hybrid-astar", "astar-only"):
        unused.add("expert")
    if system in ("hybrid-expert", "expert-only"):
        unused |= {"astar", "astar_backups"}
    if system not in ("rl", "hybrid-expert", "hybrid-astar"):
        unused.add("policy_weights")
    unused |= {"threshold", "collision_weights"} if trigger == "corridor" else {"trigger_range_m"}
    return unused


def ignored_settings(config: SystemConfig) -> list[str]:
    """Settings (away from their defaults) that change nothing for the system asked for, each named with its
    flag and who takes it: the command line refuses them, `make_system` warns (they used to be ignored in
    silence: `--threshold 0.3 --system rl` flew plain rl)."""
    defaults = SystemConfig()
    system = config.system
    found = []
    if system in ("rl", "straight", "dodge"):  # the trigger settings pass: a loop over every system sets them
        for flag, name in (("--expert", "expert"), ("--astar", "astar"), ("--threshold", "threshold"),
                           ("--collision-weights", "collision_weights")):
            if getattr(config, name) != getattr(defaults, name):
                found.append(f"{flag} is for the systems that hand over (hybrid-expert, hybrid-astar, expert-only, "
                             f"astar-only); {system} flies alone")
    if config.expert != defaults.expert and system in ("hybrid-astar", "astar-only"):
        found.append(f"--expert is for hybrid-expert and expert-only; {system}'s contingency is A* (--astar)")
    if config.astar != defaults.astar and system in ("hybrid-expert", "expert-only"):
        found.append(f"--astar is for hybrid-astar and astar-only; {system}'s contingency is the expert")
    if config.trigger == "corridor" and (config.threshold != defaults.threshold or config.collision_weights):
        found.append("--threshold and --collision-weights set the learned trigger; --trigger corridor uses "
                     "--trigger-range")
    if config.trigger != "corridor" and config.trigger_range_m != defaults.trigger_range_m:
        found.append("--trigger-range is for --trigger corridor")
    if config.policy_weights is not None and system not in ("rl", "hybrid-expert", "hybrid-astar"):
        found.append(f"--policy-weights is for the systems with the RL pilot (rl, hybrid-expert, hybrid-astar); "
                     f"{system} flies none")
    if config.depth_weights is not None and config.depth == "true":
        found.append("--depth-weights sets the depth CNN; with --depth true nothing reads it")
    return found


def predictor_for(config: SystemConfig) -> str:
    """The predictor a system's learned trigger reads unless one is asked for: the one trained beside its pilot
    (`registry.default_predictor`)."""
    return default_predictor(config.nominal, config.system, config.policy_weights, config.depth)


def depth_weights_for(config: SystemConfig) -> str | None:
    """The depth CNN a system flies on (None on true depth): the one asked for; else, around the RL pilot, the
    one its policy was trained on (its sidecar's `config.depth_weights`), so that a policy trained on another CNN
    is never flown on the default one unasked; else the registry's default for the system
    (`DEFAULT_DEPTH_BY_SYSTEM`, else `DEFAULT_DEPTH`)."""
    if config.depth != "estimated":
        return None
    if config.depth_weights:
        return config.depth_weights
    if config.nominal == "rl":
        policy = weights_path(config.policy_weights or DEFAULT_POLICY[config.depth])
        sidecar = policy.with_suffix(".json")
        remedy = f"restore it (git checkout -- {sidecar}, in a source checkout) or retrain the policy"
        trained_on = (read_json(sidecar, remedy).get("config", {}).get("depth_weights") if sidecar.exists() else None)
        if trained_on:
            return str(trained_on)
    # Around the straight pilot the CNN is the system's, not its predictor's: `collision_straight`, trained on
    # `depth`, flies best on `depth_mix` (docs/safety.md, "expert-only on the course family").
    return DEFAULT_DEPTH_BY_SYSTEM.get(config.system, DEFAULT_DEPTH)


def _env(config: SystemConfig, course: EnvConfig | None, render_mode: str | None) -> Any:
    env = StreetCourseEnv(course or load_course(config.course), render_mode=render_mode)
    if config.depth == "estimated":
        from monoavoid.perception.estimator import with_estimated_depth

        return with_estimated_depth(env, depth_weights_for(config))
    return env


def _rl_pilot(config: SystemConfig, key: str) -> Pilot:
    from monoavoid.policy.pilot import RLPilot

    return RLPilot(config.policy_weights or DEFAULT_POLICY[config.depth], depth_key=key)


def _trigger(config: SystemConfig, env_config: EnvConfig, key: str) -> Any:
    if config.trigger == "corridor":
        return CorridorTrigger(env_config, depth_key=key, range_m=config.trigger_range_m)
    from monoavoid.safety.predictor import LearnedPredictor

    predictor = LearnedPredictor(config.collision_weights or predictor_for(config), depth_key=key)
    folded = predictor.sidecar.get("alarm_at")
    if folded is not None and config.threshold != SystemConfig.threshold:
        log.warning("this predictor has the threshold %s folded in (its 0.5 is the trained network's %s); a "
                    "threshold of %s on top moves its alarms again", folded, folded, config.threshold)
    return predictor


def _pilot(config: SystemConfig, env_config: EnvConfig) -> Pilot:
    key = depth_key(config.depth)
    if config.system == "straight":
        return StraightPilot()
    if config.system == "dodge":
        return DepthDodgePilot(env_config, depth_key=key)
    nominal = _rl_pilot(config, key) if config.nominal == "rl" else StraightPilot()
    if config.system == "rl":
        return nominal
    if config.system in ("expert-only", "hybrid-expert"):
        contingency: Any = make_expert(config.expert, env_config, key)
    else:
        contingency = AStarPlanner(env_config, key, memory=config.astar == "improved", backups=config.astar_backups)
    return HybridPilot(nominal, _trigger(config, env_config, key), contingency, config.threshold,
                       handback_cap=config.handback_cap, shield=config.shield or "off")  # resolved in __post_init__


def make_system(name: str | SystemConfig = "hybrid-expert", depth: str | None = None,
                course: str | EnvConfig | None = None,
                render_mode: str | None = None, **options: Any) -> tuple[Any, Pilot]:
    """The env and the pilot of system `name` (one of SYSTEMS), ready for `rollout(env, pilot, seed)`.

    Unless told otherwise it flies the shipped defaults: on estimated depth the course-family pilot `policy_mix`
    on its CNN `depth_mix`, guarded by its predictor `collision_mix`, with the remembering expert
    (docs/DESIGN.md, "The defaults"); `policy_weights="policy", expert="improved"` is the paper-course system
    of the reproduced tables.

    Args:
        name: a system name, or a whole SystemConfig (then `depth` and `options` override its fields).
        depth: "estimated" (the depth CNN reads the camera; the paper's system and the default) or "true".
        course: the course: a shipped name ("dense", `monoavoid.list_courses()`), a .toml course file, or an
            EnvConfig (default: the config's `course`, the paper's street).
        render_mode: "rgb_array" for `env.render()` frames (camera beside a chase view), or None.
        **options: any other SystemConfig field (expert, trigger, threshold, policy_weights, ...).
    """
    if depth is not None:
        options["depth"] = depth
    if course is not None and not isinstance(course, EnvConfig):
        options["course"] = str(course)
    if isinstance(name, SystemConfig):
        if {"system", "trigger"} & options.keys() and "shield" not in options \
                and name.shield == default_shield(name.system, name.trigger):
            options["shield"] = None  # the default shield of the system asked for, not of the one replaced
        config = replace(name, **options)
    else:
        config = SystemConfig(system=name, **options)
    for ignored in ignored_settings(config):  # the command line refuses these; here a caller may mean well
        log.warning("%s: ignored", ignored)
    env = _env(config, course if isinstance(course, EnvConfig) else None, render_mode)
    return env, _pilot(config, env.unwrapped.config)
