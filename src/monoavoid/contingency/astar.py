"""The A* contingency policy of the paper's appendix (Procedures A-D and the rules around them).

Procedure B: 1x16 occupancy from the middle three depth rows (a column is occupied if a cell is < 10 m).
Procedure C: each contiguous occupied block becomes a square: near face at the block's minimum depth, width =
the block's share of the field of view at that depth (FOV width / 16 per column), as deep as it is wide,
rotated by the heading the map was taken at. Procedure D: a rectangle as wide as the track and max(5 m, far
corner) deep; sight lines at +-45 deg from the heading; goal = any cell past the far edge; 8-connected 1 m moves;
A* (networkx.astar_path) from the drone's position. Procedure A runs B, C, D on the current depth map.

Rules (appendix): stop; A; "no obstacles" -> fly forward 4 m (or until 0.5 m from the boundary); a path ->
follow it; no path -> rotate right 30 deg and retry, then back and left 30 deg, then back and reverse 1 m and
repeat once; still none -> hand back. Interpretation: grid cells within `inflate_m` (default: the drone's
collision radius plus `CLEARANCE_M`) of a square are blocked, because the planner plans the drone's centre and the
squares understate the cars; and the drone turns
back to its original heading before it hands back, since the nominal pilot flies heading-relative commands.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import networkx as nx
import numpy as np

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
from monoavoid.contingency.geometry import OBSTACLE_RANGE_M, CameraGeometry, middle_row_depth
from monoavoid.sim.actions import velocity_action
from monoavoid.sim.config import EnvConfig
from monoavoid.sim.quadrotor import wrap_angle

MOVES = [(1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1)]  # (forward, left) in metres


def occupancy(depth: np.ndarray, range_m: float = OBSTACLE_RANGE_M) -> np.ndarray:
    """Procedure B: (cols,) bool."""
    return middle_row_depth(depth) < range_m


@dataclass(frozen=True)
class Square:
    """An obstacle square in the local planning frame (x forward along the street from the drone, y = world y)."""

    corners: np.ndarray  # (4, 2)

    def contains(self, points: np.ndarray, inflate_m: float = 0.0) -> np.ndarray:
        """Whether points (N, 2) lie inside the square grown by `inflate_m` (distance to a convex polygon)."""
        a = self.corners
        b = np.roll(a, -1, axis=0)
        # A square of no area (an obstacle read at 0 m, e.g. a non-finite depth cell: a point at the drone) contains
        # nothing; grown by `inflate_m` it blocks the disc round that point. (Every cross product of a point-square
        # is 0, which would otherwise put every point inside it.)
        area2 = float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]))
        inside = np.full(len(points), area2 != 0.0)
        for p0, p1 in zip(a, b, strict=True):
            edge = p1 - p0
            cross = edge[0] * (points[:, 1] - p0[1]) - edge[1] * (points[:, 0] - p0[0])
            inside &= cross >= 0
        if inflate_m <= 0:
            return inside
        dist = np.full(len(points), np.inf)
        for p0, p1 in zip(a, b, strict=True):
            edge = p1 - p0
            length2 = float(edge @ edge)
            if length2 == 0.0:  # a degenerate edge: the distance to its point
                dist = np.minimum(dist, np.linalg.norm(points - p0, axis=1))
                continue
            t = np.clip(((points - p0) @ edge) / length2, 0, 1)
            dist = np.minimum(dist, np.linalg.norm(points - (p0 + t[:, None] * edge), axis=1))
        return inside | (dist < inflate_m)


def obstacle_squares(depth: np.ndarray, geometry: CameraGeometry, heading_rad: float, origin_y_m: float,
                     range_m: float = OBSTACLE_RANGE_M) -> list[Square]:
    """Procedure C, in the planning frame (drone at x = 0, y = origin_y_m; camera heading `heading_rad`)."""
    occupied = occupancy(depth, range_m)
    d = middle_row_depth(depth)
    squares = []
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    col = 0
    n = len(occupied)
    while col < n:
        if not occupied[col]:
            col += 1
            continue
        end = col
        while end + 1 < n and occupied[end + 1]:
            end += 1
        near = float(d[col : end + 1].min())
        fov_width = 2 * near * math.tan(geometry.half_fov_rad)
        width = (end - col + 1) * fov_width / n
        left = near * float(geometry.tan_edges[col])  # lateral offset of the block's left edge at `near`
        local = np.array([[near, left], [near, left - width], [near + width, left - width], [near + width, left]])
        # Camera frame (forward, left) -> planning frame: rotate by the heading, shift to the drone.
        world = np.column_stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1] + origin_y_m])
        # Counter-clockwise order for `contains`.
        centre = world.mean(axis=0)
        order = np.argsort(np.arctan2(world[:, 1] - centre[1], world[:, 0] - centre[0]))
        squares.append(Square(world[order]))
        col = end + 1
    return squares


@dataclass
class Plan:
    """What Procedure A returned, for plots: the squares, the rectangle depth and the path (planning frame)."""

    status: str  # "no_obstacles", "path", "no_path"
    squares: list[Square] = field(default_factory=list)
    path: np.ndarray | None = None  # (k, 2) waypoints, x forward from the drone, y world
    depth_m: float = 0.0
    origin: tuple[float, float] = (0.0, 0.0)  # (x since the activation began, world y) of the drone when planning
    activation: int = 0  # which activation of the option (0, 1, ...) made this plan


def plan_path(squares: list[Square], origin_y_m: float, heading_rad: float, track_half_width_m: float,
              inflate_m: float = 0.25, min_depth_m: float = 5.0) -> tuple[np.ndarray | None, float]:
    """Procedure D: the shortest 8-connected 1 m path from (0, origin_y) past the far edge of the rectangle.

    Returns (waypoints (k, 2) or None, rectangle depth)."""
    # a noisy odometry reading can put the drone past the edge: plan from just inside it
    origin_y_m = float(np.clip(origin_y_m, -track_half_width_m + 1e-6, track_half_width_m - 1e-6))
    far = max([min_depth_m] + [float(sq.corners[:, 0].max()) for sq in squares])
    depth = math.ceil(far)
    # Whole-metre offsets from the drone that stay on the track: y = origin + j in [-half width, +half width].
    lateral = np.arange(-math.floor(track_half_width_m + origin_y_m), math.floor(track_half_width_m - origin_y_m) + 1)
    xs = np.arange(0, depth + 1)
    nodes = np.array([(x, origin_y_m + j) for x in xs for j in lateral], float)
    # The drone's centre keeps `inflate_m` from the track edges too (with the default, its radius plus CLEARANCE_M:
    # that is how the shipped figures were measured).
    free = np.abs(nodes[:, 1]) <= track_half_width_m - inflate_m
    # Sight lines at +-45 deg from the heading: the lateral offset across the heading may not exceed the offset
    # along it.
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    rel = nodes - np.array([0.0, origin_y_m])
    along = c * rel[:, 0] + s * rel[:, 1]
    across = -s * rel[:, 0] + c * rel[:, 1]
    free &= np.abs(across) <= along + 1e-9
    free[(nodes[:, 0] == 0) & (nodes[:, 1] == origin_y_m)] = True  # the start, at the apex
    for square in squares:
        free &= ~square.contains(nodes, inflate_m)
    n_x, n_j = len(xs), len(lateral)
    free = free.reshape(n_x, n_j)
    ids = np.arange(n_x * n_j).reshape(n_x, n_j)
    j0 = int(np.flatnonzero(lateral == 0)[0])
    edges = []
    # All moves of one kind at once (vectorised: this loop runs 8 times, not once per edge).
    for dx, dj in MOVES:
        x_src = slice(max(0, -dx), n_x - max(0, dx))
        j_src = slice(max(0, -dj), n_j - max(0, dj))
        x_dst = slice(max(0, dx), n_x - max(0, -dx))
        j_dst = slice(max(0, dj), n_j - max(0, -dj))
        ok = free[x_src, j_src] & free[x_dst, j_dst]
        src, dst = ids[x_src, j_src][ok], ids[x_dst, j_dst][ok]
        if not len(src):
            continue
        midpoints = (nodes[src] + nodes[dst]) / 2
        clear = np.ones(len(src), bool)
        for square in squares:
            clear &= ~square.contains(midpoints, inflate_m)
        weight = math.hypot(dx, dj)
        edges += [(int(u), int(v), weight) for u, v in zip(src[clear], dst[clear], strict=True)]
    graph = nx.Graph()
    graph.add_weighted_edges_from(edges)
    goal = "goal"
    graph.add_weighted_edges_from((int(i), goal, 0.0) for i in ids[-1][free[-1]])
    start = int(ids[0, j0])
    if start not in graph or goal not in graph:
        return None, float(depth)

    def remaining(node, _goal) -> float:
        return 0.0 if node == goal else max(0.0, depth - nodes[node][0])

    try:
        route = nx.astar_path(graph, start, goal, heuristic=remaining, weight="weight")
    except nx.NetworkXNoPath:
        return None, float(depth)
    return nodes[route[:-1]], float(depth)


class Stage(enum.Enum):
    STOPPING = "stopping"
    PLAN = "plan"
    ROTATE = "rotate"
    BACKUP = "backup"
    FOLLOW = "follow"
    FORWARD = "forward"
    RESTORE = "restore"  # turn back to the original heading before handing back
    DONE = "done"


# The attempts of the appendix, in order: (heading offset deg, back up 1 m first).
ATTEMPTS = [(0, False), (-30, False), (30, False), (0, True), (-30, False), (30, False)]


def attempts_with_backups(backups: int) -> list[tuple[int, bool]]:
    """The appendix's attempts with `backups` more 1 m back-ups at the original heading first, each followed by a
    plan. Why: Procedure D's 45 deg sight lines let a path move sideways at most as far as it goes forward, so a
    drone stopped 1-2 m short of a car that fills the view beside a track edge has no path at any heading; each
    metre backed up opens the cone by a metre each side."""
    return [ATTEMPTS[0], *[(0, True)] * backups, *ATTEMPTS[1:]]


CLEARANCE_M = 0.5
"""Grid cells within the drone's radius plus this of a square (or of a track edge) are blocked. Procedure C's
squares are only as deep as the visible block is wide and often cover only the corner of a car that a few depth
columns see, so a path that just clears a square can still clip the car. On 40 validation courses (seeds
7,000,000+, hybrid-astar, estimated depth) a clearance of 0, 0.25 and 0.5 m gave 8, 3 and 0 collisions and 28, 26
and 29 completions (docs/hybrid.md)."""


MEMORY_BEHIND_M = 8.0
"""How far behind the drone a remembered square is kept (a car is at most ~5 m long; a truck 8 m)."""
MEMORY_EVERY_STEPS = 3
"""A frame's squares are remembered every this many steps (consecutive frames see the same cars)."""


class SquareMemory:
    """Procedure C's squares of earlier frames (every MEMORY_EVERY_STEPS-th), placed by dead reckoning along the
    street (v_x at the control rate) in the world y they already carry, and forgotten MEMORY_BEHIND_M behind the
    drone: a car that has left the camera's view beside the drone stays known. Used by the improved A* and by
    the improved expert with memory."""

    def __init__(self, config: EnvConfig, depth_key: str, geometry: CameraGeometry) -> None:
        self.config, self.depth_key, self.geometry = config, depth_key, geometry
        self.reset()

    def reset(self) -> None:
        self.odometry_m = 0.0  # dead-reckoned along the street since the episode began
        self.remembered: list[tuple[float, Square]] = []  # (odometry when seen, square in that frame's plan frame)
        self._frames = 0

    def update(self, obs: dict[str, np.ndarray]) -> None:
        """One control step: dead-reckon and remember what the frame shows."""
        kin = obs["kinematics"]
        if not (math.isfinite(float(kin[1])) and math.isfinite(float(kin[0])) and math.isfinite(float(kin[9]))):
            return
        self.odometry_m += float(kin[1]) * self.config.control_dt_s
        self._frames += 1
        if self._frames % MEMORY_EVERY_STEPS == 0:
            depth = obs[self.depth_key]
            if occupancy(depth).any():
                squares = obstacle_squares(depth, self.geometry, float(kin[9]), float(kin[0]))
                self.remembered += [(self.odometry_m, sq) for sq in squares]
        # Forget what lies far behind: a square's far corner more than MEMORY_BEHIND_M behind the drone.
        self.remembered = [(at, sq) for at, sq in self.remembered
                           if at + float(sq.corners[:, 0].max()) > self.odometry_m - MEMORY_BEHIND_M]

    def squares(self) -> list[Square]:
        """The remembered squares in the current planning frame (x from the drone now, world y)."""
        return [Square(sq.corners - np.array([self.odometry_m - at, 0.0])) for at, sq in self.remembered]


class AStarPlanner:
    """The appendix's A* option. `plans` keeps every Procedure A result of the current activation.

    `memory=True` is the improved A* (as the improved expert is to Algorithm 1): Procedure C's squares of earlier
    frames are kept, placed by dead reckoning along the street (v_x at 10 Hz) and the world y the squares are
    already in, so a car that has left the camera's view beside the drone is still on the map Procedure D plans
    on. It reads every frame of the episode (`observe`, which the hybrid calls on the nominal pilot's steps too)."""

    def __init__(self, config: EnvConfig | None = None, depth_key: str = "depth", inflate_m: float | None = None,
                 speed_mps: float = 1.5, yaw_rate_rps: float = 0.6, memory: bool = False, backups: int = 0) -> None:
        self.config = config or EnvConfig()
        self.depth_key = depth_key
        self.geometry = CameraGeometry.from_config(self.config)
        self.track_m = self.config.course.track_half_width_m
        self.inflate_m = self.config.drone.collision_radius_m + CLEARANCE_M if inflate_m is None else inflate_m
        self.speed_mps = speed_mps
        self.yaw_rate_rps = yaw_rate_rps
        self.stage = Stage.DONE
        self.plans: list[Plan] = []
        self.all_plans: list[Plan] = []  # every plan since construction, for plots
        self.activations = 0
        self.memory = memory
        if backups < 0:
            raise ValueError(f"backups must be >= 0, got {backups}")
        self.attempts = attempts_with_backups(backups)
        self.square_memory = SquareMemory(self.config, depth_key, self.geometry)  # read only with memory

    @property
    def remembered(self) -> list[tuple[float, Square]]:
        return self.square_memory.remembered

    def reset(self) -> None:
        """A new episode: no plan in progress, no remembered squares."""
        self.stage = Stage.DONE
        self.plans = []
        self.square_memory.reset()

    def observe(self, obs: dict[str, np.ndarray]) -> None:
        """A frame the option does not fly (the nominal pilot's): dead-reckon and remember what it shows."""
        if self.memory:
            self.square_memory.update(obs)

    def remembered_squares(self) -> list[Square]:
        """The remembered squares in the current planning frame (x from the drone now, world y)."""
        return self.square_memory.squares()

    @property
    def finished(self) -> bool:
        return self.stage is Stage.DONE

    def start(self, obs: dict[str, np.ndarray]) -> None:
        self.track_m = track_half_width(obs, self.config.course.track_half_width_m)
        self.stage = Stage.STOPPING
        self.activations += 1
        self.steps = 0
        self.x_m = 0.0  # dead-reckoned along the street since the activation
        self.home_yaw = 0.0
        self.attempt = 0
        self.plans = []
        self.waypoints: list[np.ndarray] = []
        self.goal_x = 0.0
        self.target_yaw = 0.0
        self.backup_from = 0.0
        self.pending_backup = False

    def _advance(self, obs: dict[str, np.ndarray]) -> None:
        self.x_m += float(obs["kinematics"][1]) * self.config.control_dt_s
        if self.memory:
            self.square_memory.update(obs)

    def procedure_a(self, obs: dict[str, np.ndarray]) -> Plan:
        y = float(obs["kinematics"][0])
        yaw = float(obs["kinematics"][9])
        depth = obs[self.depth_key]
        squares = obstacle_squares(depth, self.geometry, yaw, y) if occupancy(depth).any() else []
        if self.memory:  # what earlier frames saw beside and just behind the drone, too
            squares = squares + [sq for sq in self.remembered_squares() if float(sq.corners[:, 0].max()) > -1.0]
        if not squares:
            return Plan("no_obstacles", origin=(self.x_m, y))
        path, rect_depth = plan_path(squares, y, yaw, self.track_m, self.inflate_m)
        return Plan("path" if path is not None else "no_path", squares, path, rect_depth, (self.x_m, y))

    def _plan(self, obs: dict[str, np.ndarray]) -> None:
        plan = self.procedure_a(obs)
        plan.activation = self.activations - 1
        self.plans.append(plan)
        self.all_plans.append(plan)
        yaw = float(obs["kinematics"][9])
        if plan.status == "path":
            assert plan.path is not None
            self.waypoints = [np.array([self.x_m + p[0], p[1]]) for p in plan.path[1:]]
            self.stage = Stage.FOLLOW
        elif plan.status == "no_obstacles":
            self.goal_x = 4.0  # metres along the current heading
            self.forward_start = (self.x_m, float(obs["kinematics"][0]))
            self.forward_yaw = yaw
            self.stage = Stage.FORWARD
        else:
            self.attempt += 1
            if self.attempt >= len(self.attempts):
                self.target_yaw = self.home_yaw
                self.stage = Stage.RESTORE
                return
            offset_deg, back_up = self.attempts[self.attempt]
            self.target_yaw = self.home_yaw + math.radians(offset_deg)
            self.pending_backup = back_up  # backing up happens at the original heading, after turning back
            self.stage = Stage.ROTATE

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if not kinematics_finite(obs):
            # Stop and hover; the stage carries on from the next good step. Dead-reckon x only from a finite v_x
            # (one NaN would poison x for the rest of the activation).
            if math.isfinite(float(obs["kinematics"][1])):
                self._advance(obs)
            return hover_on_bad_kinematics(self, obs)
        self.steps += 1
        self._advance(obs)
        kin = obs["kinematics"]
        y, yaw = float(kin[0]), float(kin[9])
        if self.stage is Stage.STOPPING:
            if speed(obs) > STOPPED_MPS and self.steps < MAX_STOP_STEPS:
                return hold_still()
            # The heading at the stop, as the appendix reads. Known (docs/contingency.md, "Found, not yet
            # changed"): after an activation cut short mid-turn this is not the street's heading.
            self.home_yaw = yaw
            self.stage = Stage.PLAN
        if self.stage is Stage.BACKUP:
            if self.backup_from - self.x_m < 1.0:
                return fly_world(-0.5, 0.0, yaw, yaw_rate=0.0)
            self.stage = Stage.PLAN
            return hold_still()
        if self.stage in (Stage.ROTATE, Stage.RESTORE):
            error = wrap_angle(self.target_yaw - yaw)
            if abs(error) > math.radians(2.0) or speed(obs) > STOPPED_MPS:
                rate = float(np.clip(2.0 * error, -self.yaw_rate_rps, self.yaw_rate_rps))
                return velocity_action(0.0, 0.0, rate)
            if self.stage is Stage.RESTORE:
                self.stage = Stage.DONE
                return hold_still()
            if self.pending_backup:
                self.pending_backup = False
                self.backup_from = self.x_m
                self.stage = Stage.BACKUP
                return hold_still()
            self.stage = Stage.PLAN
            return hold_still()  # plan on the next frame, taken at the new heading
        if self.stage is Stage.PLAN:
            self._plan(obs)
        if self.stage is Stage.FOLLOW:
            while self.waypoints and np.hypot(*(self.waypoints[0] - (self.x_m, y))) < 0.3:
                self.waypoints.pop(0)
            if not self.waypoints:
                self.target_yaw = self.home_yaw
                self.stage = Stage.RESTORE
                return hold_still()
            dx, dy = self.waypoints[0] - (self.x_m, y)
            norm = math.hypot(dx, dy)
            return fly_world(self.speed_mps * dx / norm, self.speed_mps * dy / norm, yaw, yaw_rate=0.0)
        if self.stage is Stage.FORWARD:
            x0, y0 = self.forward_start
            travelled = math.hypot(self.x_m - x0, y - y0)
            near_boundary = abs(y) >= self.track_m - 0.5 and abs(self.forward_yaw) > 1e-3
            if travelled >= self.goal_x or near_boundary:
                self.target_yaw = self.home_yaw
                self.stage = Stage.RESTORE
                return hold_still()
            v = 2.0
            return fly_world(v * math.cos(self.forward_yaw), v * math.sin(self.forward_yaw), yaw, yaw_rate=0.0)
        return hold_still()
