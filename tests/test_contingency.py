import math

import numpy as np
import pytest

from monoavoid.contingency.astar import AStarPlanner, Square, obstacle_squares, occupancy, plan_path
from monoavoid.contingency.expert import ImprovedExpert, PaperExpert, choose_side
from monoavoid.contingency.geometry import corridor_blocked
from monoavoid.contingency.trigger import CorridorTrigger

from .synthetic import GEOMETRY, depth_map, obs_for


# ----------------------------------------------------------------------------------------- expert rule
@pytest.mark.parametrize(
    "columns, y, side",
    [
        ((), 0.0, 1),  # nothing seen, drone on the middle: right half clear -> fly left
        (range(9, 13), 0.5, -1),  # obstacle right, drone left: right half not clear -> fly right (towards it)
        (range(3, 7), 0.5, 1),  # obstacle left, drone left: right half clear -> fly left (towards it)
        (range(3, 7), -0.5, 1),  # obstacle left, drone right: left half not clear -> fly left (towards it)
        (range(9, 13), -0.5, -1),  # obstacle right, drone right: left half clear -> fly right
        (range(0, 16), 2.0, -1),  # wall to wall, drone left: fly right
        (range(0, 16), -2.0, 1),  # wall to wall, drone right: fly left
    ],
)
def test_algorithm_1_as_written(columns, y, side):
    assert choose_side(depth_map(columns), y) == side


def test_the_intuitive_reading_is_not_what_we_implement():
    # "Fly to the clear side" would send a drone left of the middle with an obstacle on the right to the left;
    # Algorithm 1 as written sends it right (towards the side where the obstacle is seen).
    assert choose_side(depth_map(range(9, 13)), 1.0) == -1


def _run_option(option, depth, y0, steps=80):
    """Integrate lateral velocity commands on a point (no dynamics) to see where the option sends the drone."""
    y, vx = y0, 0.0
    option.start(obs_for(depth, y))
    for _ in range(steps):
        action = option.act(obs_for(depth, y, vx))
        y += float(action[1]) * 3.0 * 0.1
        vx = float(action[0]) * 4.0
        if option.finished:
            break
    return y, option.finished


def test_paper_expert_flies_to_within_half_a_metre_of_the_boundary():
    y, finished = _run_option(PaperExpert(), depth_map(range(6, 10)), 0.3)
    assert finished and 4.45 <= abs(y) <= 4.8


def test_improved_expert_stops_when_its_corridor_is_clear():
    expert = ImprovedExpert()
    y = 0.0
    expert.start(obs_for(depth_map(range(6, 10)), y))
    for _ in range(200):
        # Obstacle 1.8 m wide centred at y = 0.5, 6 m ahead: columns of its lateral extent seen from y.
        lateral_left, lateral_right = 0.5 + 0.9 - y, 0.5 - 0.9 - y
        cols = [c for c in range(16) if GEOMETRY.tan_edges[c + 1] * 6 < lateral_left and GEOMETRY.tan_edges[c] * 6 > lateral_right]
        action = expert.act(obs_for(depth_map(cols), y))
        y += float(action[1]) * 3.0 * 0.1
        if expert.phase.value == "passing":
            break
    assert expert.phase.value == "passing"
    assert abs(y - 0.5) >= 0.9 + 0.6  # beside the obstacle, not at the boundary
    assert abs(y) < 4.0


# ------------------------------------------------------------------------------------------ corridor
def test_corridor_check_sees_only_obstacles_in_front():
    assert corridor_blocked(depth_map([7, 8]), GEOMETRY, 0.5, 8.0)
    assert not corridor_blocked(depth_map([0, 1]), GEOMETRY, 0.5, 8.0)  # off to the side
    assert not corridor_blocked(depth_map([7, 8], distance=9.0), GEOMETRY, 0.5, 8.0)  # too far
    assert not corridor_blocked(depth_map([7, 8], rows=(0, 8)), GEOMETRY, 0.5, 8.0)  # not in the middle rows
    trigger = CorridorTrigger(range_m=8.0)
    assert trigger.probability(obs_for(depth_map([8])), np.zeros(3)) == 1.0


# ------------------------------------------------------------------------------------------ A* pieces
def test_occupancy_and_squares_from_a_centred_block():
    depth = depth_map(range(6, 10), distance=8.0)
    assert occupancy(depth).tolist() == [False] * 6 + [True] * 4 + [False] * 6
    (square,) = obstacle_squares(depth, GEOMETRY, heading_rad=0.0, origin_y_m=0.0)
    # 4 of 16 columns of a 90 deg FOV at 8 m: FOV width 16 m, so 4 m wide, centred, 8..12 m ahead.
    assert square.corners[:, 0].min() == pytest.approx(8.0) and square.corners[:, 0].max() == pytest.approx(12.0)
    assert square.corners[:, 1].min() == pytest.approx(-2.0) and square.corners[:, 1].max() == pytest.approx(2.0)


def test_squares_rotate_with_the_heading():
    depth = depth_map([7, 8], distance=5.0)
    (square,) = obstacle_squares(depth, GEOMETRY, heading_rad=math.radians(90), origin_y_m=1.0)
    # Looking left (+y), an obstacle 5 m ahead lies at y = 1 + 5..6.25, x around 0.
    assert square.corners[:, 1].min() == pytest.approx(6.0) and abs(square.corners[:, 0]).max() <= 0.7
    assert len(obstacle_squares(depth_map([0, 1, 5, 6]), GEOMETRY, 0.0, 0.0)) == 2


def test_no_obstacle_plan_goes_straight_ahead():
    path, depth = plan_path([], 0.0, 0.0, 5.0, inflate_m=0.0)
    assert depth == 5.0
    assert path[:, 1].tolist() == [0.0] * 6 and path[:, 0].tolist() == [0, 1, 2, 3, 4, 5]


def test_path_around_a_square_is_shortest():
    square = Square(np.array([[2.0, -1.0], [4.0, -1.0], [4.0, 1.0], [2.0, 1.0]]))
    path, depth = plan_path([square], 0.0, 0.0, 5.0, inflate_m=0.25)
    assert depth == 5.0
    # Blocked cells: y in -1..1 for x in 2..4 (grown by 0.25 m). The shortest 8-connected route around
    # (1 diagonal out, along, 1 diagonal back is not needed: goal is any x >= 5) costs 2 sqrt(2) + 3.
    steps = np.diff(path, axis=0)
    cost = float(np.hypot(steps[:, 0], steps[:, 1]).sum())
    assert cost == pytest.approx(3 + 2 * math.sqrt(2))
    assert all(not square.contains(path, 0.25).any() for _ in [0])
    assert path[-1, 0] >= 5


@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_a_drone_beside_the_boundary_plans_towards_the_open_track(side):
    # Drone 0.6 m from the edge on `side`, a car ahead from that edge to 2.5 m in: the only way is across the track.
    # (The grid once spanned the offsets mirrored about the drone: near an edge it offered only the edge side.)
    car = Square(np.array([[3.5, 2.5], [6.0, 2.5], [6.0, 5.0], [3.5, 5.0]]) * np.array([1.0, side]))
    if side < 0:
        car = Square(car.corners[::-1].copy())  # keep the corners counter-clockwise
    path, _ = plan_path([car], 4.4 * side, 0.0, 5.0, inflate_m=0.25)
    assert path is not None and not car.contains(path, 0.25).any()
    assert np.all(np.abs(path[:, 1]) <= 5.0 - 0.25)
    beside_car = (path[:, 0] >= 3.5) & (path[:, 0] <= 6.0)
    assert np.all(path[beside_car, 1] * side <= 2.25)  # it went round on the open side
    assert np.all(np.diff(path[:, 1]) * side <= 0)  # never towards the near edge


def test_sight_lines_limit_the_first_moves():
    # A square right in front leaves only detours wider than the 45 deg wedge allows near the drone.
    square = Square(np.array([[1.0, -3.0], [3.0, -3.0], [3.0, 3.0], [1.0, 3.0]]))
    path, _ = plan_path([square], 0.0, 0.0, 5.0, inflate_m=0.0)
    assert path is None  # going round needs |y| = 4 at x = 1..3, outside the wedge |y| <= x
    square = Square(np.array([[3.0, -2.5], [5.0, -2.5], [5.0, 2.5], [3.0, 2.5]]))
    path, _ = plan_path([square], 0.0, 0.0, 5.0, inflate_m=0.0)
    assert path is not None and np.all(np.abs(path[:, 1]) <= path[:, 0] + 1e-9)


def test_blocked_goal_and_wall_to_wall():
    wall = Square(np.array([[2.0, -6.0], [3.0, -6.0], [3.0, 6.0], [2.0, 6.0]]))
    assert plan_path([wall], 0.0, 0.0, 5.0)[0] is None
    depth = depth_map(range(16), distance=3.0)
    planner = AStarPlanner()
    planner.start(obs_for(depth))
    plan = planner.procedure_a(obs_for(depth))
    assert plan.status == "no_path" and len(plan.squares) == 1



def test_astar_plans_from_a_reading_past_the_track_edge():
    # A noisy odometry reading 2 cm past the edge still plans (it raised IndexError).
    path, _ = plan_path([], 5.02, 0.0, 5.0)
    assert path is not None

def test_astar_option_tries_right_left_then_backs_up_and_hands_back():
    planner = AStarPlanner()
    wall = depth_map(range(16), distance=3.0)
    yaw, vx = 0.0, 0.0
    planner.start(obs_for(wall))
    yaws = []
    for _ in range(600):
        action = planner.act(obs_for(wall, vx=vx, yaw=yaw))
        yaw += float(action[2]) * 0.1
        vx = float(action[0]) * 4.0 * math.cos(yaw)
        yaws.append(yaw)
        if planner.finished:
            break
    assert planner.finished
    assert [p.status for p in planner.plans] == ["no_path"] * 6
    assert min(yaws) == pytest.approx(-math.radians(30), abs=0.05) and max(yaws) == pytest.approx(math.radians(30), abs=0.05)
    assert abs(yaw) < math.radians(3)  # back to the original heading


def test_backing_up_opens_the_sight_lines_round_a_car_beside_the_edge():
    # The drone 0.44 m from the right edge, a car 1.5 m ahead from 0.6 m to 2 m in from that edge: the 45 deg sight
    # lines allow no path round it at any distance under ~3.3 m, and one once backed up 3 m.
    def car_ahead(gap_m: float) -> Square:
        return Square(np.array([[gap_m, -4.4], [gap_m + 4.5, -4.4], [gap_m + 4.5, -3.0], [gap_m, -3.0]]))

    assert plan_path([car_ahead(1.5)], -4.56, 0.0, 5.0, inflate_m=0.75)[0] is None
    assert plan_path([car_ahead(2.5)], -4.56, 0.0, 5.0, inflate_m=0.75)[0] is None
    path, _ = plan_path([car_ahead(4.5)], -4.56, 0.0, 5.0, inflate_m=0.75)
    assert path is not None and not car_ahead(4.5).contains(path, 0.75).any()


def test_the_astar_option_with_back_ups_backs_up_at_its_heading_before_turning():
    from monoavoid.contingency.astar import ATTEMPTS, attempts_with_backups

    assert attempts_with_backups(0) == ATTEMPTS
    assert attempts_with_backups(2)[:3] == [(0, False), (0, True), (0, True)] and attempts_with_backups(2)[3:] == ATTEMPTS[1:]
    with pytest.raises(ValueError, match="backups"):
        AStarPlanner(backups=-1)
    planner = AStarPlanner(backups=2)
    wall = depth_map(range(16), distance=3.0)
    yaw, vx, x = 0.0, 0.0, 0.0
    planner.start(obs_for(wall))
    xs, yaws = [], []
    for _ in range(900):
        action = planner.act(obs_for(wall, vx=vx, yaw=yaw))
        yaw += float(action[2]) * 0.1
        vx = float(action[0]) * 4.0 * math.cos(yaw)
        x += vx * 0.1
        xs.append(x)
        yaws.append(yaw)
        if planner.finished:
            break
    assert planner.finished and [p.status for p in planner.plans] == ["no_path"] * 8
    first_turn = next(i for i, y in enumerate(yaws) if abs(y) > math.radians(5))
    assert xs[first_turn] == pytest.approx(-2.0, abs=0.3)  # two metres backed up before the first turn
    assert min(xs) == pytest.approx(-3.0, abs=0.4)  # and the appendix's own metre after the turns


def test_improved_side_choice_takes_the_shorter_way_and_never_crosses_an_obstacle_beside():
    from monoavoid.contingency.expert import nearest_free_side

    # A 2 m wide obstacle 6 m ahead, centred 0.5 m left of the drone: the shorter way round is to the right.
    cols = [c for c in range(16) if GEOMETRY.tan_edges[c + 1] * 6 < 1.5 and GEOMETRY.tan_edges[c] * 6 > -0.5]
    assert nearest_free_side(depth_map(cols), 0.0, GEOMETRY, 0.65, 4.5) == -1
    # Nothing in the corridor: no move.
    assert nearest_free_side(depth_map([0]), 0.0, GEOMETRY, 0.65, 4.5) == 0
    # The same obstacle ahead, plus a car beside on the right (1.2 m away, seen in the rightmost column):
    # going right would cross it, so the expert goes left.
    depth = depth_map(cols)
    depth[3:6, 15] = 1.2
    assert nearest_free_side(depth, 0.0, GEOMETRY, 0.65, 4.5) == 1


def test_improved_expert_on_a_false_alarm_flies_on_or_hands_back_at_once():
    from monoavoid.contingency.expert import Phase

    clear = depth_map([])
    expert = ImprovedExpert(pass_on_false_alarm=False)
    expert.start(obs_for(clear))
    expert.act(obs_for(clear))
    assert expert.finished
    expert = ImprovedExpert()  # default: fly forward on its line for pass_distance_m, then hand back
    expert.start(obs_for(clear))
    action = expert.act(obs_for(clear))
    assert expert.phase is Phase.PASSING and action[0] > 0 and expert.side == 0
    for _ in range(30):  # 6 m at 3 m/s
        if expert.finished:
            break
        expert.act(obs_for(clear, vx=3.0))
    assert expert.finished


def test_improved_expert_never_sidesteps_into_a_car_at_its_corner_and_squeezes_past():
    """The hybrid's failure it fixes: the RL pilot in the lane between a parked car and the right boundary,
    an alarm at the car's rear corner, and (before) a sidestep left into the car."""
    from monoavoid.contingency.expert import Phase, nearest_free_side

    # The car's corner 1 m ahead, filling the left half of the view down to the drone's own line.
    cols = [c for c in range(16) if GEOMETRY.tan_edges[c] * 1.0 > -0.3]
    depth = depth_map(cols, distance=1.0)
    y = -4.6  # beyond the 4.5 m sidestep limit: no room to the right
    assert nearest_free_side(depth, y, GEOMETRY, 0.65, 4.5) == 0  # no side is safe (left is the car itself)
    expert = ImprovedExpert()
    expert.start(obs_for(depth, y=y))
    action = expert.act(obs_for(depth, y=y))
    assert expert.phase is Phase.PASSING or expert.finished  # on its own line, never a sidestep
    assert expert.side == 0
    assert not expert.finished or np.allclose(action[1], 0)


def test_improved_expert_breaks_a_deadlock_by_sidestepping_towards_the_middle():
    from monoavoid.contingency.expert import DEADLOCK_ACTIVATIONS, Phase

    clear = depth_map([])
    expert = ImprovedExpert(pass_on_false_alarm=False)  # each activation ends at once: the turn-taking loop
    expert.reset()
    for _ in range(DEADLOCK_ACTIVATIONS):
        expert.start(obs_for(clear, y=-4.6))
        expert.act(obs_for(clear, y=-4.6))
        assert expert.finished
    expert.start(obs_for(clear, y=-4.6))
    action = expert.act(obs_for(clear, y=-4.6))
    # Towards the middle (left, +y), away from the right boundary; its corridor is clear, so it goes on to clearing.
    assert expert.side == 1 and expert.phase in (Phase.SIDESTEP, Phase.CLEARING) and action[1] > 0
    expert.reset()
    expert.start(obs_for(clear, y=-4.6))
    expert.act(obs_for(clear, y=-4.6))
    assert expert.finished  # a new episode starts with no deadlock count
    # ... and its first activation is not counted against the last one of the episode before (it was, so an
    # episode's flight depended on which episode its worker had flown before it)
    expert.reset()
    expert.start(obs_for(clear, y=-4.6))
    assert expert.short_activations == 0


def test_the_improved_astar_keeps_a_car_that_left_the_view_beside_the_drone():
    from monoavoid.sim.config import EnvConfig

    config = EnvConfig()
    # A car 6 m ahead, left of the centre (columns 2-6), seen while the nominal pilot flies at 3 m/s; then the
    # drone is beside it and the camera sees open road.
    car_ahead = depth_map(columns=range(2, 7), distance=6.0)
    open_road = depth_map()
    planners = {memory: AStarPlanner(config, memory=memory) for memory in (False, True)}
    for planner in planners.values():
        planner.reset()
        for _ in range(9):  # 0.9 s at 3 m/s: 2.7 m on; the car's near face is then ~3.3 m ahead
            planner.observe(obs_for(car_ahead, vx=3.0))
        for _ in range(12):  # 1.2 s more: the drone is now beside the car, which is out of view
            planner.observe(obs_for(open_road, vx=3.0))
    for planner in planners.values():
        planner.start(obs_for(open_road))  # the hand-over: a start keeps the map, an episode's reset clears it
    forgetful = planners[False].procedure_a(obs_for(open_road))
    remembering = planners[True].procedure_a(obs_for(open_road))
    assert forgetful.status == "no_obstacles" and not forgetful.squares
    assert remembering.status == "path" and remembering.squares
    left_of_centre = [sq for sq in remembering.squares if sq.corners[:, 1].mean() > 0]
    assert left_of_centre and min(float(sq.corners[:, 0].min()) for sq in left_of_centre) < 1.0  # beside the drone
    assert remembering.path is not None and np.all(remembering.path[:, 1] <= 0.5)  # so the plan keeps right of it
    planners[True].reset()
    assert not planners[True].remembered  # a new episode starts with an empty map


def _decided_side(expert, obs):
    expert.start(obs)
    expert._decide(obs)
    return expert.side, expert.phase


def test_the_remembering_expert_never_sidesteps_into_an_obstacle_it_saw_beside_it():
    """A car ahead, mostly right of the drone: the shorter sidestep is to the left. With a car remembered beside
    the drone on the left (out of the camera's view now), the remembering expert goes right instead; with cars
    remembered on both sides it sidesteps neither way and passes forward on its line."""
    from monoavoid.contingency.expert import Phase

    obs = obs_for(depth_map(columns=range(7, 13), distance=5.0))
    assert _decided_side(ImprovedExpert(), obs) == (1, Phase.SIDESTEP)
    remembering = ImprovedExpert(memory=True)
    left_car = Square(np.array([[-1.5, 1.2], [1.5, 1.2], [1.5, 3.0], [-1.5, 3.0]]))
    remembering.square_memory.remembered = [(0.0, left_car)]
    assert remembering.sides_beside(0.0) == {1}
    assert _decided_side(remembering, obs) == (-1, Phase.SIDESTEP)
    right_car = Square(np.array([[-1.5, -3.0], [1.5, -3.0], [1.5, -1.2], [-1.5, -1.2]]))
    remembering.square_memory.remembered = [(0.0, left_car), (0.0, right_car)]
    assert _decided_side(remembering, obs) == (0, Phase.PASSING)
    far_ahead = Square(np.array([[6.0, 1.2], [8.0, 1.2], [8.0, 3.0], [6.0, 3.0]]))  # still in view: not beside
    remembering.square_memory.remembered = [(0.0, far_ahead)]
    assert remembering.sides_beside(0.0) == set()
    remembering.reset()
    assert remembering.square_memory.remembered == [] and ImprovedExpert().sides_beside(0.0) == set()


def test_the_remembering_expert_breaks_a_deadlock_away_from_an_obstacle_beside_it():
    """The deadlock's sidestep towards the middle obeys the same rule: with a car remembered beside the drone on
    the middle side it goes the other way (measured: on `dense` the deadlock came beside the car being passed and
    the sidestep towards the middle flew into it); with cars on both sides it still sidesteps towards the middle
    (passing forward there ended at once, and the turn-taking went on to the timeout)."""
    from monoavoid.contingency.expert import DEADLOCK_ACTIVATIONS, Phase

    clear = obs_for(depth_map(), y=-0.8)
    left_car = Square(np.array([[-2.0, -0.2], [1.0, -0.2], [1.0, 1.6], [-2.0, 1.6]]))  # beside, towards the middle
    right_car = Square(np.array([[-2.0, -3.0], [1.0, -3.0], [1.0, -1.4], [-2.0, -1.4]]))
    for remembered, side, phase in (([], 1, Phase.SIDESTEP), ([left_car], -1, Phase.SIDESTEP),
                                    ([left_car, right_car], 1, Phase.SIDESTEP)):
        expert = ImprovedExpert(memory=True)
        expert.square_memory.remembered = [(0.0, square) for square in remembered]
        expert.short_activations = DEADLOCK_ACTIVATIONS
        assert _decided_side(expert, clear) == (side, phase), remembered
    forgetful = ImprovedExpert()  # `--expert improved` (no memory) flies as before
    forgetful.short_activations = DEADLOCK_ACTIVATIONS
    assert _decided_side(forgetful, clear) == (1, Phase.SIDESTEP)


def test_the_remembering_expert_dead_reckons_what_it_saw():
    """Frames that show a car ahead are remembered (every 3rd step) and slide back as the drone flies on."""
    expert = ImprovedExpert(memory=True)
    car_ahead = obs_for(depth_map(columns=range(2, 6), distance=4.0), vx=3.0)  # left of the nose, 4 m ahead
    for _ in range(3):
        expert.observe(car_ahead)
    assert expert.square_memory.remembered
    clear = obs_for(depth_map(), vx=3.0)
    for _ in range(12):  # 12 steps at 3 m/s: 3.6 m on, so the car's face (4 m ahead) is now beside the drone
        expert.observe(clear)
    assert expert.sides_beside(0.0) == {1}


# ----------------------------------------------------------------------------------------- changes being measured
def test_expert_specs_name_a_variant_and_its_changes():
    from monoavoid.contingency.expert import canonical_expert, make_expert, parse_expert
    from monoavoid.system.systems import SystemConfig

    assert parse_expert("remembering") == ("remembering", ("turn-check",))  # kept by the rule (2026-12-18)
    assert canonical_expert("remembering+turn-check") == "remembering" and parse_expert("improved") == ("improved", ())
    assert parse_expert("improved+replan+own-lane") == ("improved", ("own-lane", "replan"))  # CHANGES's order
    assert canonical_expert("improved+replan+turn-check") == "improved+turn-check+replan"
    expert = make_expert("remembering+turn-check+replan")
    assert expert.memory and expert.turn_check and expert.replan and not expert.own_lane
    plain = make_expert("remembering")
    assert plain.memory and plain.turn_check and not (plain.own_lane or plain.replan)
    improved = make_expert("improved")
    assert not (improved.memory or improved.turn_check or improved.own_lane or improved.replan)
    for spec, named in (("remembering+wobble", "wobble"), ("paper+replan", "Algorithm 1"), ("smart", "smart"),
                        ("improved+replan+replan", "twice")):
        with pytest.raises(ValueError, match=named):
            parse_expert(spec)
    with pytest.raises(ValueError, match="wobble"):
        SystemConfig(expert="remembering+wobble")
    assert SystemConfig(expert="remembering+replan+turn-check").expert == "remembering+replan"  # one spelling


def test_turn_check_never_turns_round_across_what_lies_beside():
    """A sidestep right meets the boundary with the corridor still blocked: the expert turns round and crosses
    the track, unless (turn-check) a car lies beside the drone on the left, remembered or in view."""
    from monoavoid.contingency.expert import Phase

    blocked = obs_for(depth_map(range(6, 10), distance=5.0), y=-4.6)
    left_car = Square(np.array([[-1.5, -3.5], [1.5, -3.5], [1.5, -1.7], [-1.5, -1.7]]))
    near_left = depth_map(range(6, 10), distance=5.0)
    near_left[3:6, 0] = 1.5  # the leftmost column: a car 1.5 m away, still in view
    for turn_check, remembered, depth, turns in ((False, [left_car], blocked["depth"], True),
                                                 (True, [left_car], blocked["depth"], False),
                                                 (True, [], blocked["depth"], True),
                                                 (True, [], near_left, False)):
        expert = ImprovedExpert(memory=True, turn_check=turn_check)
        expert.start(blocked)
        expert.square_memory.remembered = [(0.0, square) for square in remembered]
        expert.side, expert.phase = -1, Phase.SIDESTEP
        done = expert._sidestep_done(obs_for(depth, y=-4.6))
        assert (expert.side == 1 and not done) if turns else (expert.side == -1 and done), (turn_check, remembered)


def test_own_lane_reads_the_drone_where_it_is_not_where_the_grid_ends():
    """A drone in the edge lane (y = 4.8 m, the grid stops at 4.5 m) with a car ahead whose span ends at
    4.65 m: its own corridor is clear, but the grid's edge point is not."""
    from monoavoid.contingency.expert import nearest_free_side

    y = 4.8
    cols = [c for c in range(16) if GEOMETRY.tan_edges[c] * 6 > -1.8 and GEOMETRY.tan_edges[c + 1] * 6 < -0.8]
    depth = depth_map(cols)
    assert nearest_free_side(depth, y, GEOMETRY, 0.65, 4.5) != 0
    assert nearest_free_side(depth, y, GEOMETRY, 0.65, 4.5, own_lane=True) == 0
    assert nearest_free_side(depth, 0.0, GEOMETRY, 0.65, 4.5, own_lane=True) == nearest_free_side(
        depth, 0.0, GEOMETRY, 0.65, 4.5)  # inside the grid the two agree
    # Past the grid's end with its own lane blocked and the grid's end free: the move is back onto the track
    # (it tied with the move off it, and the tie went outward: review).
    assert nearest_free_side(depth_map([6], 4.0), y, GEOMETRY, 0.65, 4.5, own_lane=True) == -1
    assert nearest_free_side(depth_map([6], 4.0), -y, GEOMETRY, 0.65, 4.5, own_lane=True) != -1


def test_what_turn_check_reads_as_beside_in_view():
    from monoavoid.contingency.expert import _sides_near

    assert _sides_near(depth_map(range(6, 10), distance=2.0), GEOMETRY, 0.65) == set()  # dead ahead: not beside
    beside = depth_map()
    beside[3:6, 0] = 1.5
    assert _sides_near(beside, GEOMETRY, 0.65) == {1}
    beside[3:6, 15] = 1.5
    assert _sides_near(beside, GEOMETRY, 0.65) == {1, -1}


def test_replan_stops_the_pass_in_front_of_the_next_obstacle_and_chooses_again():
    from monoavoid.contingency.expert import MAX_REPLANS, Phase

    clear = depth_map([])
    next_car = depth_map(range(6, 10), distance=3.0)  # across the line, 3 m ahead
    for replan in (False, True):
        expert = ImprovedExpert(replan=replan)
        expert.start(obs_for(clear))
        expert.act(obs_for(clear))
        assert expert.phase is Phase.PASSING  # a false alarm: on along its line
        expert.act(obs_for(next_car, vx=2.5))
        if not replan:  # 3 m is beyond the pass's 2 m stop: it flies on, then hands back at 1.5 m
            assert expert.phase is Phase.PASSING
            expert.act(obs_for(depth_map(range(6, 10), distance=1.5), vx=2.5))
            assert expert.finished
            continue
        assert expert.phase is Phase.STOPPING and expert.replans == 1
        expert.act(obs_for(next_car, vx=0.0))  # stopped: a side is chosen again
        assert expert.phase is Phase.SIDESTEP and expert.side != 0
    # A pass that began in front of an obstacle (no side free, an obstacle beside) is what was chosen: no
    # replan, so an activation there stays as short as before and the deadlock count still sees it.
    cornered = depth_map(range(6, 10), distance=1.8)
    for replan in (False, True):
        expert = ImprovedExpert(replan=replan)
        expert.start(obs_for(clear))
        expert.act(obs_for(clear))
        expert.phase = Phase.PASSING  # as `_pass_forward` leaves it
        expert.replan_armed = None
        expert.act(obs_for(cornered, vx=0.3))
        assert expert.finished and expert.replans == 0, replan
    expert.replans = MAX_REPLANS  # the last allowed: a pass that meets an obstacle ends as before
    expert.replan_armed = True
    expert.phase = Phase.PASSING
    expert.act(obs_for(depth_map(range(6, 10), distance=1.5), vx=2.5))
    assert expert.finished
