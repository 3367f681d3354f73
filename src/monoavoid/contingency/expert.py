"""The expert contingency policy of the paper's appendix (Algorithm 1) and a corridor-clearing variant.

Algorithm 1, as written: stop; take a depth map; if the drone is right of the track's middle (y < 0) and the
LEFT half of the middle three rows has no cell nearer than 10 m, fly right to within 0.5 m of the right
boundary, else fly left to within 0.5 m of the left boundary; mirrored when it is left of the middle (or on it).
Both branches fly towards the side where the obstacle is seen, all the way to the far boundary (measured on
the idealised surrogate: 100 % completion; the "intuitive" reading - fly to the clear side - loops at a
boundary and times out; a test pins this reading).

`ImprovedExpert` (the paper's "more carefully designed expert"): the same side choice, but it keeps flying
sideways only until its own depth map shows the forward corridor clear (plus a margin, so the car's corner is
passed), then flies forward past the obstacle before it hands back; it turns round once at a boundary.
"""

from __future__ import annotations

import enum

import numpy as np

from monoavoid.contingency.astar import SquareMemory
from monoavoid.contingency.base import (
    MAX_STOP_STEPS,
    STOPPED_MPS,
    fly_world,
    hold_still,
    hover_on_bad_kinematics,
    kinematics_finite,
    speed,
    track_half_width,
)
from monoavoid.contingency.geometry import OBSTACLE_RANGE_M, CameraGeometry, corridor_blocked, middle_row_depth
from monoavoid.sim.config import EnvConfig


class Phase(enum.Enum):
    STOPPING = "stopping"
    SIDESTEP = "sidestep"
    CLEARING = "clearing"  # improved expert only: sideways margin after the corridor looks clear
    PASSING = "passing"  # improved expert only: forward past the obstacle
    DONE = "done"


def choose_side(depth: np.ndarray, y_m: float, range_m: float = OBSTACLE_RANGE_M) -> int:
    """Algorithm 1's decision: +1 = fly left (+y), -1 = fly right (-y)."""
    d = middle_row_depth(depth)
    half = len(d) // 2
    left_clear = not (d[:half] < range_m).any()
    right_clear = not (d[half:] < range_m).any()
    if y_m < 0:  # right of the middle of the track
        return -1 if left_clear else 1
    return 1 if right_clear else -1


class PaperExpert:
    """Algorithm 1 of the appendix."""

    name = "paper"

    def __init__(self, config: EnvConfig | None = None, depth_key: str = "depth", lateral_mps: float = 2.0,
                 boundary_margin_m: float = 0.5) -> None:
        self.config = config or EnvConfig()
        self.depth_key = depth_key
        self.lateral_mps = lateral_mps
        self.boundary_margin_m = boundary_margin_m
        self.track_m = self.config.course.track_half_width_m
        self.target_abs_y = self.track_m - boundary_margin_m
        self.phase = Phase.DONE
        self.side = 0
        self.steps = 0
        self.stop_steps = 0  # steps of the current stop (an activation that chooses again stops again)

    def reset(self) -> None:
        """A new episode: no manoeuvre in progress (an episode can end mid-manoeuvre)."""
        self.phase = Phase.DONE
        self.side = 0
        self.steps = 0
        self.stop_steps = 0

    @property
    def finished(self) -> bool:
        return self.phase is Phase.DONE

    def start(self, obs: dict[str, np.ndarray]) -> None:
        self.track_m = track_half_width(obs, self.config.course.track_half_width_m)
        self.target_abs_y = self.track_m - self.boundary_margin_m
        self.phase = Phase.STOPPING
        self.side = 0
        self.steps = 0
        self.stop_steps = 0

    def _decide(self, obs: dict[str, np.ndarray]) -> None:
        self.side = choose_side(obs[self.depth_key], float(obs["kinematics"][0]))
        self.phase = Phase.SIDESTEP

    def _sidestep_done(self, obs: dict[str, np.ndarray]) -> bool:
        return self.side * float(obs["kinematics"][0]) >= self.target_abs_y

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if not kinematics_finite(obs):
            return hover_on_bad_kinematics(self, obs)  # the phase carries on from the next good step
        self.steps += 1
        yaw = float(obs["kinematics"][9])
        y = float(obs["kinematics"][0])
        if self.phase is Phase.STOPPING:
            self.stop_steps += 1
            if speed(obs) > STOPPED_MPS and self.stop_steps < MAX_STOP_STEPS:
                return hold_still()
            self._decide(obs)
        if self.phase is Phase.SIDESTEP and self._sidestep_done(obs):
            self._after_sidestep(obs)
        if self.phase is Phase.SIDESTEP:
            # Slow down over the last metre so the drone stops near the target line.
            target = self.side * self.target_abs_y
            vy = float(np.clip(2.0 * (target - y) + 0.3 * self.side, -self.lateral_mps, self.lateral_mps))
            return fly_world(0.0, vy, yaw, yaw_rate=-yaw)
        return self._act_after(obs)

    def _after_sidestep(self, obs: dict[str, np.ndarray]) -> None:
        self.phase = Phase.DONE

    def _act_after(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return hold_still()


def nearest_free_side(depth: np.ndarray, y_m: float, geometry: CameraGeometry, half_width_m: float,
                      track_limit_m: float, range_m: float = OBSTACLE_RANGE_M, beside_m: float = 2.5,
                      own_lane: bool = False) -> int:
    """+1 (left) or -1 (right): the side with the shorter sideways move to a lateral position whose corridor
    misses every middle-row cell nearer than `range_m`; 0 when the drone's own corridor is already free.

    Each near cell blocks the lateral span it covers at its depth, grown by the corridor half width. A move may
    not cross a span from a cell nearer than `beside_m` (an obstacle beside the drone, not ahead of it).
    `own_lane`: ask whether the drone's own lateral position is blocked, not the nearest point of the search
    grid, which stops 0.5 m inside the track edge (a drone in the edge lane was read as where the grid ends)."""
    d = middle_row_depth(depth)
    near = d < range_m
    grid = np.arange(-track_limit_m, track_limit_m + 1e-9, 0.05)
    blocked = np.zeros(grid.shape, bool)
    wall = np.zeros(grid.shape, bool)
    own_blocked = own_wall = False
    for i in np.flatnonzero(near):
        lo = y_m + d[i] * geometry.tan_edges[i + 1] - half_width_m
        hi = y_m + d[i] * geometry.tan_edges[i] + half_width_m
        inside = (grid > lo) & (grid < hi)
        blocked |= inside
        own_blocked |= lo < y_m < hi
        if d[i] < beside_m:
            wall |= inside
            own_wall |= lo < y_m < hi
    here = int(np.clip(np.searchsorted(grid, y_m), 0, len(grid) - 1))
    if not own_lane:
        own_blocked, own_wall = bool(blocked[here]), bool(wall[here])
    if not own_blocked:
        return 0
    # An obstacle beside the drone whose span covers the drone itself (the drone is at its corner): never move
    # towards the side it lies on; that side is where it is (measured: the RL pilot in the 0.8 m lane between a
    # parked car and the boundary, an alarm at the car's rear corner, and a sidestep into the car).
    toward_wall = 0
    if own_wall:
        beside = np.flatnonzero(near & (d < beside_m))
        centre = np.mean([y_m + d[i] * 0.5 * (geometry.tan_edges[i] + geometry.tan_edges[i + 1]) for i in beside])
        toward_wall = 1 if centre > y_m else -1
    moves: dict[int, float] = {}
    for side, step in ((1, 1), (-1, -1)):
        if side == toward_wall:
            continue
        j = here
        while 0 <= j < len(grid) and blocked[j]:
            if wall[j] and not own_wall:
                break
            j += step
        if 0 <= j < len(grid) and not blocked[j]:
            if own_lane and (grid[j] - y_m) * side < 0:
                continue  # the drone is past the grid's end: the free point there lies the other way, on the track
            moves[side] = abs(grid[j] - y_m)
    if not moves:
        return 0
    return min(moves, key=lambda s: moves[s])


def _obstacle_beside(depth: np.ndarray, y_m: float, geometry: CameraGeometry, half_width_m: float,
                     beside_m: float = 2.5) -> bool:
    """A middle-row cell nearer than `beside_m` whose lateral span, grown by the corridor, covers the drone."""
    d = middle_row_depth(depth)
    for i in np.flatnonzero(d < beside_m):
        lo = y_m + d[i] * geometry.tan_edges[i + 1] - half_width_m
        hi = y_m + d[i] * geometry.tan_edges[i] + half_width_m
        if lo < y_m < hi:
            return True
    return False


def _sides_near(depth: np.ndarray, geometry: CameraGeometry, half_width_m: float, beside_m: float = 2.5) -> set[int]:
    """The sides (+1 left, -1 right) on which this frame shows a middle-row cell nearer than `beside_m` lying
    wholly outside the drone's corridor (+-`half_width_m`) on that side; a cell in the corridor is the obstacle
    ahead, not one beside."""
    d = middle_row_depth(depth)
    sides = set()
    for i in np.flatnonzero(d < beside_m):
        if d[i] * geometry.tan_edges[i + 1] > half_width_m:  # its right edge is left of the corridor
            sides.add(1)
        elif d[i] * geometry.tan_edges[i] < -half_width_m:
            sides.add(-1)
    return sides


BESIDE_BEHIND_M = 2.5  # a remembered square this far behind the drone's nose may still be beside it (a car ~4.5 m)
BESIDE_AHEAD_M = 2.0  # ... or this far ahead: at 45 deg half FOV, a car 2 m to the side is out of view this close
SHORT_ACTIVATION_STEPS = 3
DEADLOCK_ACTIVATIONS = 3
REPLAN_RANGE_M = 3.5  # `replan`: an obstacle this near in the pass's corridor stops it (2.5 m/s needs ~1.5 m)
MAX_REPLANS = 2  # ... and a side is chosen again at most this often in one activation
CHANGES = ("turn-check", "own-lane", "replan")
"""Modifiers of the improved expert, off by default, each measured by the rule in docs/contingency.md:
`--expert remembering+replan`."""


class ImprovedExpert(PaperExpert):
    """Sidesteps until the forward corridor is clear (+ margin), passes the obstacle, then hands back.

    Unlike Algorithm 1 it picks the side with the shorter sideways move to a free corridor and never sidesteps
    across an obstacle beside the drone (measured: with estimated depth, a false alarm beside a parked car made
    Algorithm 1's rule fly the drone sideways into that car); when no side is free it falls back to Algorithm 1."""

    name = "improved"

    def __init__(self, config: EnvConfig | None = None, depth_key: str = "depth", corridor_half_width_m: float = 0.65,
                 clear_margin_m: float = 0.35, pass_distance_m: float = 6.0, pass_on_false_alarm: bool = True,
                 memory: bool = False, turn_check: bool = False, own_lane: bool = False, replan: bool = False,
                 **kwargs) -> None:
        super().__init__(config, depth_key, **kwargs)
        self.memory = memory
        """Remember what earlier frames showed (`SquareMemory`, as the improved A*), and never sidestep towards
        a remembered obstacle beside the drone: on a street of cars on both sides, the car being passed has left
        the camera's 90 deg view when the alarm comes (measured on `clutter`: docs/courses.md)."""
        self.turn_check = turn_check
        """At the boundary, turn round only if nothing lies beside the drone on the other side (remembered, or
        nearer than 2.5 m in this frame); else pass forward on the line reached."""
        self.own_lane = own_lane
        """The free-side search asks about the drone's own lateral position (`nearest_free_side`)."""
        self.replan = replan
        """An obstacle in the pass's corridor within REPLAN_RANGE_M stops the pass and a side is chosen again
        (up to MAX_REPLANS times), instead of handing the drone back in front of it. Only an obstacle that came
        across the line during the pass: one already there when it began is what the pass was chosen for
        (passing forward beside a car, or in front of one with no side free), and stopping for it again would
        only lengthen an activation the deadlock count must see as short."""
        self.replans = 0
        self.replan_armed: bool | None = None  # set on the pass's first step: was its corridor clear then?
        self.pass_on_false_alarm = pass_on_false_alarm
        self.short_activations = 0
        self.geometry = CameraGeometry.from_config(self.config)
        self.corridor_half_width_m = corridor_half_width_m
        self.clear_margin_m = clear_margin_m
        self.pass_distance_m = pass_distance_m
        self.turned = False
        self.square_memory = SquareMemory(self.config, depth_key, self.geometry)

    def reset(self) -> None:
        """A new episode: forget the deadlock count, the last activation (whose length `start` reads: left over,
        it made an episode's first activation depend on the episode flown before it) and the remembered
        obstacles."""
        super().reset()
        self.short_activations = 0
        self.turned = False
        self.square_memory.reset()

    def observe(self, obs: dict[str, np.ndarray]) -> None:
        """A frame the nominal pilot flies: with memory, dead-reckon and remember what it shows."""
        if self.memory:
            self.square_memory.update(obs)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self.observe(obs)
        return super().act(obs)

    def sides_beside(self, y_m: float) -> set[int]:
        """With memory: the sides (+1 left, -1 right) on which a remembered obstacle lies beside the drone (its
        x span meets [-BESIDE_BEHIND_M, BESIDE_AHEAD_M], where a 90 deg camera no longer sees it) anywhere
        between the drone and that track edge."""
        if not self.memory:
            return set()
        sides = set()
        for square in self.square_memory.squares():
            x, y = square.corners[:, 0], square.corners[:, 1]
            if x.max() < -BESIDE_BEHIND_M or x.min() > BESIDE_AHEAD_M:
                continue
            if y.min() > y_m:
                sides.add(1)
            elif y.max() < y_m:
                sides.add(-1)
        return sides

    def start(self, obs: dict[str, np.ndarray]) -> None:
        # Count activations in a row that ended within a few steps: the nominal pilot and this option taking
        # turns in front of an obstacle that neither passes (measured: 1000+ activations, then a timeout).
        if self.steps > 0 and self.phase is Phase.DONE:
            self.short_activations = self.short_activations + 1 if self.steps <= SHORT_ACTIVATION_STEPS else 0
        super().start(obs)
        self.turned = False
        self.replans = 0
        self.replan_armed = None
        self.clear_at_y = 0.0
        self.passed_m = 0.0
        self.obstacle_ahead_m = 0.0

    def _decide(self, obs: dict[str, np.ndarray]) -> None:
        depth = obs[self.depth_key]
        y = float(obs["kinematics"][0])
        if self.short_activations >= DEADLOCK_ACTIVATIONS:
            # Deadlock: sidestep towards the middle of the track (away from the nearer boundary, where the
            # drone has room) until the corridor is clear, then pass. Not into a remembered obstacle beside the
            # drone when the other side has none: this branch once skipped that check, and in a dense street
            # the deadlock came beside the car being passed, on its middle side, and the sidestep flew into it
            # (`sides_beside`). With obstacles beside on both sides it still sidesteps: passing forward there
            # ends at once in front of the next car, and the turn-taking starts again (measured: timeouts).
            self.short_activations = 0
            middle = 1 if y <= 0 else -1
            blocked = self.sides_beside(y)
            self.side = -middle if middle in blocked and -middle not in blocked else middle
            self.phase = Phase.SIDESTEP
            return
        side = nearest_free_side(depth, y, self.geometry, self.corridor_half_width_m, self.target_abs_y,
                                 own_lane=self.own_lane)
        clear = side == 0 and not corridor_blocked(depth, self.geometry, self.corridor_half_width_m, OBSTACLE_RANGE_M)
        if clear and not self.pass_on_false_alarm:
            self.side = 0
            self.phase = Phase.DONE  # a false alarm: nothing in the corridor once stopped
            return
        if clear or (side == 0 and _obstacle_beside(depth, y, self.geometry, self.corridor_half_width_m)):
            # Corridor clear although the predictor fired, or no free side with an obstacle right beside
            # (sidestepping either way meets it or the boundary): fly forward on the current line past what
            # is near. Handing straight back to the nominal pilot, whose intended action the predictor judged
            # dangerous, made the two take turns (stop, one step, alarm, stop: measured, 1000+ activations and
            # a timeout). PASSING stops at once if anything comes within 2 m ahead.
            self._pass_forward(depth, y)
            return
        self.side = side if side != 0 else choose_side(depth, y)
        blocked = self.sides_beside(y)
        if self.side in blocked:
            if -self.side not in blocked:
                self.side = -self.side  # not into what the camera no longer shows
            else:  # obstacles beside on both sides: neither sidestep is safe; pass forward on this line
                self._pass_forward(depth, y)
                return
        self.phase = Phase.SIDESTEP

    def _pass_forward(self, depth: np.ndarray, y: float) -> None:
        """No sidestep: fly forward on the current line past the nearest obstacle ahead."""
        self.side = 0
        self.clear_at_y = y
        d = middle_row_depth(depth)
        self.obstacle_ahead_m = float(d.min()) if d.min() < OBSTACLE_RANGE_M else 0.0
        self.phase = Phase.PASSING

    def _sidestep_done(self, obs: dict[str, np.ndarray]) -> bool:
        depth = obs[self.depth_key]
        y = float(obs["kinematics"][0])
        if not corridor_blocked(depth, self.geometry, self.corridor_half_width_m, OBSTACLE_RANGE_M):
            return True
        if self.side * y >= self.target_abs_y:
            if self.turned:
                return True
            self.turned = True  # the boundary came first: try the other side once
            if self.turn_check and -self.side in self.sides_beside(y) | _sides_near(
                depth, self.geometry, self.corridor_half_width_m
            ):
                return True  # not across what lies beside the drone: pass forward on this line
            self.side = -self.side
        return False

    def _after_sidestep(self, obs: dict[str, np.ndarray]) -> None:
        self.clear_at_y = float(obs["kinematics"][0])
        d = middle_row_depth(obs[self.depth_key])
        near = d[d < OBSTACLE_RANGE_M]
        self.obstacle_ahead_m = float(near.min()) if near.size else 0.0
        self.phase = Phase.CLEARING

    def _act_after(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        yaw = float(obs["kinematics"][9])
        y = float(obs["kinematics"][0])
        if self.phase is Phase.CLEARING:
            target = float(np.clip(self.clear_at_y + self.side * self.clear_margin_m, -self.target_abs_y,
                                   self.target_abs_y))
            if abs(target - y) < 0.1:
                self.phase = Phase.PASSING
            else:
                return fly_world(0.0, float(np.clip(2.5 * (target - y), -1.5, 1.5)), yaw, yaw_rate=-yaw)
        if self.phase is Phase.PASSING:
            blocked_near = self.replan and corridor_blocked(
                obs[self.depth_key], self.geometry, self.corridor_half_width_m, REPLAN_RANGE_M
            )
            if self.replan_armed is None:
                self.replan_armed = not blocked_near
            if self.replan_armed and blocked_near and self.replans < MAX_REPLANS:
                # The next obstacle across the line: stop and choose again, rather than hand the drone back,
                # at speed, to the pilot the predictor has just overruled.
                self.replans += 1
                self.replan_armed = None
                self.turned = False
                self.passed_m = 0.0
                self.stop_steps = 0
                self.phase = Phase.STOPPING
                return hold_still()
            # Forward past the obstacle's far end: its face was obstacle_ahead_m away and a car is <= 5 m long.
            self.passed_m += float(obs["kinematics"][1]) * self.config.control_dt_s
            if self.passed_m >= min(self.obstacle_ahead_m + self.pass_distance_m, 16.0) or corridor_blocked(
                obs[self.depth_key], self.geometry, self.corridor_half_width_m - 0.2, 2.0
            ):
                self.phase = Phase.DONE
            else:
                # Hold the passing line (kept 0.4 m inside the track: velocity lag drifts a drone on the edge out).
                limit = self.track_m - 0.4
                line = float(np.clip(self.clear_at_y + self.side * self.clear_margin_m, -limit, limit))
                return fly_world(3.0, float(np.clip(1.5 * (line - y), -0.5, 0.5)), yaw, yaw_rate=-yaw)
        return hold_still()


VARIANTS = ("paper", "improved", "remembering")
INCLUDED = {"remembering": ("turn-check",)}
"""Changes a variant flies with, kept by the rule of docs/contingency.md (turn-check: 2026-12-18); naming them
again changes nothing."""


def parse_expert(spec: str) -> tuple[str, tuple[str, ...]]:
    """`"remembering+replan"` -> ("remembering", ("replan",)): a variant and its CHANGES, checked."""
    variant, *changes = spec.split("+")
    if variant not in VARIANTS:
        raise ValueError(f"unknown expert {variant!r}; choose one of {', '.join(VARIANTS)}, optionally followed by "
                         f"+CHANGE ({', '.join(CHANGES)}), e.g. 'remembering+replan'")
    for change in changes:
        if change not in CHANGES:
            raise ValueError(f"unknown expert change {change!r} in {spec!r}; choose from {', '.join(CHANGES)}")
        if variant == "paper":
            raise ValueError(f"expert {spec!r}: the changes modify the improved expert, not Algorithm 1 ('paper')")
    if len(set(changes)) != len(changes):
        raise ValueError(f"expert {spec!r} names a change twice")
    kept = {*changes, *INCLUDED.get(variant, ())}
    return variant, tuple(sorted(kept, key=CHANGES.index))


def canonical_expert(spec: str) -> str:
    """The spec with its changes in CHANGES's order: the same expert is the same setting (resume, reuse)."""
    variant, changes = parse_expert(spec)
    return "+".join((variant, *(c for c in changes if c not in INCLUDED.get(variant, ()))))


def make_expert(spec: str, config: EnvConfig | None = None, depth_key: str = "depth") -> PaperExpert:
    """An expert from its spec (`parse_expert`): paper, improved or remembering, with changes after `+`."""
    variant, changes = parse_expert(spec)
    if variant == "paper":
        return PaperExpert(config, depth_key)
    flags = {change.replace("-", "_"): True for change in changes}
    return ImprovedExpert(config, depth_key, memory=variant == "remembering", **flags)
