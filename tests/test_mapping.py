"""services/servo/mapping.py: the laser occupancy grid and the path planner (pure, no Zenoh)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from services.servo.mapping import OccupancyGrid, plan_path, vantage_point

RANGE_MAX_M = 5.6
ANGLES_RAD = np.linspace(math.radians(-120.0), math.radians(120.0), 683)
SENSOR_XY_BASE_M = (0.3, 0.0)


def cast_scan(pose_xy_yaw, boxes, sensor_xy_base_m=SENSOR_XY_BASE_M, no_return_m=0.0):
    """Ranges of a 683-beam, +-120 deg laser at a base pose against axis-aligned boxes
    ``(x0, y0, x1, y1)`` in the odometry frame; no return within range reads ``no_return_m``."""
    x, y, yaw = pose_xy_yaw
    c, s = math.cos(yaw), math.sin(yaw)
    ox = x + c * sensor_xy_base_m[0] - s * sensor_xy_base_m[1]
    oy = y + s * sensor_xy_base_m[0] + c * sensor_xy_base_m[1]
    dx, dy = np.cos(ANGLES_RAD + yaw), np.sin(ANGLES_RAD + yaw)
    best = np.full(ANGLES_RAD.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for x0, y0, x1, y1 in boxes:  # slab method
            tx0, tx1 = (x0 - ox) / dx, (x1 - ox) / dx
            ty0, ty1 = (y0 - oy) / dy, (y1 - oy) / dy
            t_near = np.maximum(np.minimum(tx0, tx1), np.minimum(ty0, ty1))
            t_far = np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1))
            hit = (t_far >= t_near) & (t_near > 0.0)
            best = np.where(hit & (t_near < best), t_near, best)
    return np.where(best < RANGE_MAX_M, best, no_return_m)


def scan(grid, pose, boxes, **kw):
    grid.integrate_scan(pose, SENSOR_XY_BASE_M, ANGLES_RAD, cast_scan(pose, boxes, **kw),
                        RANGE_MAX_M)


def at(grid, mask, x_m, y_m) -> bool:
    return bool(mask[grid.cell((x_m, y_m))])


def logodds_at(grid, x_m, y_m) -> float:
    return float(grid.logodds[grid.cell((x_m, y_m))])


WALL = (2.31, -3.0, 2.5, 3.0)  # its face 2.01 m ahead of the sensor at the origin pose


# --- the grid -------------------------------------------------------------------------------


def test_cell_and_centre_round_trip():
    grid = OccupancyGrid(resolution_m=0.05, half_size_m=6.0)
    assert grid.logodds.shape == (240, 240) and grid.logodds.dtype == np.float32
    row, col = grid.cell((1.23, -0.77))
    assert np.allclose(grid.centre_m(row, col), (1.225, -0.775))
    assert grid.cell((-6.0, -6.0)) == (0, 0)
    assert grid.cell((6.0, 0.0)) is None and grid.cell((0.0, -6.01)) is None


def test_wall_ahead_is_occupied_before_it_free_behind_it_unknown():
    grid = OccupancyGrid()
    for _ in range(2):  # one miss (-0.4) is not yet "seen free" (< -0.5); two are
        scan(grid, (0.0, 0.0, 0.0), [WALL])
    occ, free = grid.occupied(), grid.free()
    for y in (-1.5, -0.5, 0.0, 0.7, 2.0):
        assert at(grid, occ, 2.32, y), y
        assert at(grid, free, 1.2, y * 0.5), y
        assert logodds_at(grid, 2.8, y) == 0.0, y  # behind the wall: never seen
    assert at(grid, free, 2.2, 0.0) and not at(grid, occ, 2.2, 0.0)
    assert logodds_at(grid, -1.0, 0.0) == 0.0  # behind the robot, outside the 240 deg
    # Every occupied cell lies on the wall's face.
    rows, cols = np.nonzero(occ)
    xs = grid._centres_m[cols]
    assert rows.size > 50 and np.all((xs > 2.3) & (xs < 2.36))


@pytest.mark.parametrize("no_return_m", [0.0, RANGE_MAX_M, np.inf])
def test_no_return_frees_out_to_range_max_and_marks_nothing(no_return_m):
    grid = OccupancyGrid()
    for _ in range(2):
        scan(grid, (0.0, 0.0, 0.0), [], no_return_m=no_return_m)
    assert not grid.occupied().any()
    free = grid.free()
    assert at(grid, free, 5.7, 0.0)  # 5.4 m from the sensor at x = 0.3
    assert at(grid, free, 0.3 + 5.5 * math.cos(1.0), 5.5 * math.sin(1.0))
    assert logodds_at(grid, 6.0 - 0.01, 0.0) == 0.0  # 5.69 m: beyond range_max
    assert logodds_at(grid, 0.3 + 3.0 * math.cos(2.3), 3.0 * math.sin(2.3)) == 0.0  # > 120 deg


def test_returns_inside_the_body_are_ignored():
    grid = OccupancyGrid()
    ranges = np.full(ANGLES_RAD.shape, 0.05)  # below range_min_m = 0.08
    ranges[::2] = np.nan
    grid.integrate_scan((0.0, 0.0, 0.0), SENSOR_XY_BASE_M, ANGLES_RAD, ranges, RANGE_MAX_M)
    assert not grid.logodds.any()


def test_repeated_scans_saturate_at_the_clamp():
    grid = OccupancyGrid(clamp_logodds=4.0)
    for _ in range(10):
        scan(grid, (0.0, 0.0, 0.0), [WALL])
    assert grid.logodds.max() == pytest.approx(4.0)
    assert grid.logodds.min() == pytest.approx(-4.0)
    assert logodds_at(grid, 2.32, 0.0) == pytest.approx(4.0)
    assert logodds_at(grid, 1.0, 0.0) == pytest.approx(-4.0)


def test_one_update_per_cell_per_scan():
    grid = OccupancyGrid(hit_logodds=0.85, miss_logodds=-0.4)
    scan(grid, (0.0, 0.0, 0.0), [WALL])
    # Near the sensor dozens of beams cross the same cell: still one miss; the wall: one hit.
    assert logodds_at(grid, 0.4, 0.0) == pytest.approx(-0.4)
    assert logodds_at(grid, 2.32, 0.0) == pytest.approx(0.85)
    assert set(np.unique(grid.logodds)) <= {np.float32(0.0), np.float32(-0.4),
                                            np.float32(0.85)}


def test_a_partner_that_leaves_is_cleared():
    partner = (1.51, -0.2, 1.9, 0.2)
    grid = OccupancyGrid()
    for _ in range(10):
        scan(grid, (0.0, 0.0, 0.0), [WALL, partner])
    assert at(grid, grid.occupied(), 1.52, 0.0)
    for _ in range(5):
        scan(grid, (0.0, 0.0, 0.0), [WALL])  # it left: the beams go through to the wall
    assert not at(grid, grid.free(), 1.52, 0.0)  # not yet
    for _ in range(10):
        scan(grid, (0.0, 0.0, 0.0), [WALL])
    assert at(grid, grid.free(), 1.52, 0.0)
    assert not grid.occupied()[grid.cell((1.52, 0.0))]
    assert at(grid, grid.occupied(), 2.32, 0.0)  # the wall stays


def test_the_pose_is_honoured():
    box = (1.01, 1.01, 1.61, 1.41)  # odometry frame
    poses = [(0.0, 0.0, 0.0), (1.8, -1.0, 1.9), (-0.5, 2.5, -0.8)]
    for pose in poses:
        grid = OccupancyGrid()
        for _ in range(2):
            scan(grid, pose, [box])
        rows, cols = np.nonzero(grid.occupied())
        xs, ys = grid._centres_m[cols], grid._centres_m[rows]
        assert rows.size >= 5, pose
        tol = grid.resolution_m
        assert np.all((xs > box[0] - tol) & (xs < box[2] + tol)), pose
        assert np.all((ys > box[1] - tol) & (ys < box[3] + tol)), pose
        # The robot's own surroundings are free, wherever it stands.
        assert at(grid, grid.free(), pose[0] + 0.5 * math.cos(pose[2]),
                  pose[1] + 0.5 * math.sin(pose[2]))
        # The box's corner (1.01, 1.01) is in sight of every pose: the same cell each time.
        assert at(grid, grid.occupied(), 1.02, 1.02), pose


def test_mark_disc():
    grid = OccupancyGrid()
    disc = grid.mark_disc((1.0, -0.5), 0.3)
    rows, cols = np.nonzero(disc)
    d = np.hypot(grid._centres_m[cols] - 1.0, grid._centres_m[rows] + 0.5)
    assert np.all(d <= 0.3) and rows.size == pytest.approx(math.pi * 0.3**2 / 0.05**2, rel=0.1)
    assert grid.mark_disc((0.01, 0.01), 0.001).sum() == 1


def test_integrate_scan_time_printed():
    grid = OccupancyGrid()
    pose = (0.1, 0.2, 0.3)
    ranges = cast_scan(pose, [WALL, (-3.0, 2.0, 3.0, 2.2)])
    times_s = []
    for _ in range(20):
        t0 = time.perf_counter()
        grid.integrate_scan(pose, SENSOR_XY_BASE_M, ANGLES_RAD, ranges, RANGE_MAX_M)
        times_s.append(time.perf_counter() - t0)
    print(f"integrate_scan: median {np.median(times_s) * 1e3:.2f} ms, "
          f"min {min(times_s) * 1e3:.2f} ms per scan")
    assert grid.occupied().any()


# --- planning -------------------------------------------------------------------------------


def grid_with(boxes=(), free=True):
    """A grid seen all free (or never seen), with the cells whose centres lie in boxes
    occupied."""
    grid = OccupancyGrid()
    grid.logodds[:] = -2.0 if free else 0.0
    for x0, y0, x1, y1 in boxes:
        xs, ys = grid._centres_m, grid._centres_m
        inside = ((ys >= y0) & (ys <= y1))[:, None] & ((xs >= x0) & (xs <= x1))[None, :]
        grid.logodds[inside] = 3.0
    return grid


def samples(path, step_m=0.005):
    pts = []
    for a, b in zip(path[:-1], path[1:], strict=True):
        k = max(2, int(np.hypot(*(b - a)) / step_m) + 1)
        pts.append(a + np.linspace(0.0, 1.0, k)[:, None] * (b - a))
    return np.concatenate(pts)


def box_distance(pts, box):
    x0, y0, x1, y1 = box
    dx = np.maximum(np.maximum(x0 - pts[:, 0], pts[:, 0] - x1), 0.0)
    dy = np.maximum(np.maximum(y0 - pts[:, 1], pts[:, 1] - y1), 0.0)
    return np.hypot(dx, dy)


# Obstacle cells are those whose centres lie in the box; the box's face lies up to half a cell
# beyond them (a corner half a diagonal), and the clearance is measured from the cells' centres.
TOL_M = 0.05 * math.sqrt(2.0) / 2.0 + 0.01


def test_plan_straight_in_free_space():
    grid = grid_with()
    path = plan_path(grid, (-3.0, -2.0), (4.1, 3.3), clearance_m=0.3)
    assert path is not None and len(path) == 2
    assert np.allclose(path[0], (-3.0, -2.0)) and np.allclose(path[1], (4.1, 3.3))
    # Never seen at all: still straight (uniform cost).
    path = plan_path(grid_with(free=False), (-3.0, -2.0), (4.1, 3.3), clearance_m=0.3)
    assert path is not None and len(path) == 2


def test_plan_goes_round_a_box_with_clearance():
    box = (-0.5, -0.75, 0.5, 0.75)
    grid = grid_with([box])
    start, goal = (-2.5, 0.1), (2.5, -0.05)
    times_s = []
    for _ in range(5):
        t0 = time.perf_counter()
        path = plan_path(grid, start, goal, clearance_m=0.3)
        times_s.append(time.perf_counter() - t0)
    print(f"plan_path round a box, 12 x 12 m at 0.05 m: median {np.median(times_s) * 1e3:.1f} ms, "
          f"min {min(times_s) * 1e3:.1f} ms")
    assert path is not None and len(path) >= 3
    assert np.allclose(path[0], start) and np.allclose(path[-1], goal)
    pts = samples(path)
    assert box_distance(pts, box).min() >= 0.3 - TOL_M
    # Short: not far longer than the way round the box with its clearance and margin.
    length = sum(float(np.hypot(*(b - a))) for a, b in zip(path[:-1], path[1:], strict=True))
    assert length < 2 * math.hypot(2.0, 0.75 + 0.3 + 0.2) + 1.0 + 0.3


def test_plan_none_when_a_wall_closes_the_way():
    grid = grid_with([(-0.1, -6.0, 0.1, 6.0)])
    assert plan_path(grid, (-2.0, 0.0), (2.0, 0.0), clearance_m=0.3) is None
    # A gap wider than the robot opens it, one narrower does not.
    grid = grid_with([(-0.1, -6.0, 0.1, 1.0), (-0.1, 1.9, 0.1, 6.0)])
    assert plan_path(grid, (-2.0, 0.0), (2.0, 0.0), clearance_m=0.3) is not None
    grid = grid_with([(-0.1, -6.0, 0.1, 1.0), (-0.1, 1.4, 0.1, 6.0)])
    assert plan_path(grid, (-2.0, 0.0), (2.0, 0.0), clearance_m=0.3) is None


def test_plan_none_when_the_goal_is_blocked_or_outside():
    box = (-0.5, -0.5, 0.5, 0.5)
    grid = grid_with([box])
    assert plan_path(grid, (-2.0, 0.0), (0.0, 0.0), clearance_m=0.3) is None  # inside
    assert plan_path(grid, (-2.0, 0.0), (0.7, 0.0), clearance_m=0.3) is None  # within clearance
    assert plan_path(grid, (-2.0, 0.0), (0.9, 0.0), clearance_m=0.3) is not None


def test_plan_reaches_a_goal_within_clearance_where_the_body_fits():
    """A goal 0.4 m from a box with a clearance of 0.5: refused, but reached with a goal
    clearance of 0.35 (the base's body fits there), the path keeping the full clearance until
    near the goal; a goal 0.25 m from it: refused."""
    box = (-0.5, -0.5, 0.5, 0.5)
    grid = grid_with([box])
    assert plan_path(grid, (-2.0, 2.0), (0.9, 0.0), clearance_m=0.5) is None
    path = plan_path(grid, (-2.0, 2.0), (0.9, 0.0), clearance_m=0.5, goal_clearance_m=0.35)
    assert path is not None and np.allclose(path[-1], (0.9, 0.0))
    pts = samples(path)
    assert box_distance(pts, box).min() > 0.35 - grid.resolution_m
    far = np.linalg.norm(pts - np.array([0.9, 0.0]), axis=1) > 0.5 + 2 * grid.resolution_m
    assert box_distance(pts[far], box).min() > 0.5 - 2 * grid.resolution_m
    assert plan_path(grid, (-2.0, 2.0), (0.75, 0.0), clearance_m=0.5,
                     goal_clearance_m=0.35) is None
    assert plan_path(grid, (-2.0, 0.0), (7.0, 0.0), clearance_m=0.3) is None  # off the grid


def unknown_below(grid, y_m, free_side):
    """Leave the free cells on one side of y = y_m never seen (the obstacles stay)."""
    rows = (grid._centres_m - y_m) * free_side < 0.0
    grid.logodds[rows[:, None] & (grid.logodds < 0.0)] = 0.0


def test_plan_prefers_free_over_unknown():
    box = (-0.3, -1.0, 0.3, 1.0)
    start, goal = (-2.0, 0.0), (2.0, 0.0)
    for free_side in (+1.0, -1.0):  # the two ways round are as long: the seen one wins
        grid = grid_with([box])
        unknown_below(grid, 0.0, free_side)
        path = plan_path(grid, start, goal, clearance_m=0.3, unknown_cost=0.5)
        assert path is not None
        ys = samples(path)[:, 1] * free_side
        assert ys.max() > 1.0 and ys.min() > -0.05, free_side
    # The unknown is a cost, not a ban: a far shorter way through it is taken.
    grid = grid_with([(-0.3, -0.5, 0.3, 3.0)])
    unknown_below(grid, 0.0, +1.0)
    path = plan_path(grid, start, goal, clearance_m=0.3, unknown_cost=0.5)
    assert path is not None and samples(path)[:, 1].max() < 0.05


def test_plan_from_a_start_within_clearance_of_a_wall():
    wall = (-5.0, -0.6, 5.0, -0.5)
    grid = grid_with([wall])
    start, goal = (0.0, -0.38), (2.0, 1.0)  # 0.12 m from the wall, the clearance 0.3 m
    path = plan_path(grid, start, goal, clearance_m=0.3)
    assert path is not None and np.allclose(path[0], start) and np.allclose(path[-1], goal)
    pts = samples(path)
    away = np.hypot(*(pts - start).T) > 0.4
    assert away.any() and box_distance(pts[away], wall).min() >= 0.3 - TOL_M
    assert box_distance(pts, wall).min() >= 0.12 - TOL_M  # it never drives closer
    # The same but the goal is along the wall: it leaves the zone, it does not creep along it.
    path = plan_path(grid, start, (3.0, -0.1), clearance_m=0.3)
    assert path is not None
    pts = samples(path)
    away = np.hypot(*(pts - start).T) > 0.4
    assert box_distance(pts[away], wall).min() >= 0.3 - TOL_M


def test_plan_avoids_extra_obstacles():
    grid = grid_with()
    start, goal = (-2.0, 0.05), (2.0, 0.0)
    assert len(plan_path(grid, start, goal, clearance_m=0.3)) == 2
    disc = grid.mark_disc((0.0, 0.0), 0.4)
    path = plan_path(grid, start, goal, clearance_m=0.3, extra_obstacles=disc)
    assert path is not None and len(path) >= 3
    d = np.hypot(*samples(path).T)
    assert d.min() >= 0.4 + 0.3 - TOL_M
    assert plan_path(grid, start, (0.2, 0.1), clearance_m=0.3, extra_obstacles=disc) is None


def test_plan_on_a_map_from_scans():
    box = (0.8, -0.4, 1.4, 0.4)
    room = [(-4.0, -3.1, 4.0, -3.0), (-4.0, 3.0, 4.0, 3.1), (3.9, -3.0, 4.0, 3.0)]
    grid = OccupancyGrid()
    for pose in [(0.0, 0.0, 0.0), (0.0, 1.2, -0.5), (0.0, -1.2, 0.5)] * 2:
        scan(grid, pose, [box, *room])
    goal = (1.9, 0.0)  # behind the box: never seen, yet open
    assert grid.logodds[grid.cell(goal)] == 0.0
    path = plan_path(grid, (0.0, 0.0), goal, clearance_m=0.3)
    assert path is not None and np.allclose(path[-1], goal)
    assert box_distance(samples(path), box).min() >= 0.3 - 0.05


ROOM = [(-2.1, -2.1, 2.1, -2.0), (-2.1, 2.0, 2.1, 2.1), (-2.1, -2.0, -2.0, 2.0),
        (2.0, -2.0, 2.1, 2.0)]  # a 4 x 4 m room's walls


def test_vantage_point_looks_behind_what_hides_the_room():
    box = (0.8, -0.3, 1.2, 0.3)
    grid = OccupancyGrid()
    for yaw in (0.0, 2.1, -2.1) * 2:  # a full look round from the room's centre
        scan(grid, (0.0, 0.0, yaw), [box, *ROOM])
    v = vantage_point(grid, (0.0, 0.0), [(0.0, 0.0)], clearance_m=0.5)
    assert v is not None
    assert float(np.hypot(*v)) >= 0.8  # somewhere new ...
    assert grid.free()[grid.cell(v)]  # ... seen free ...
    assert box_distance(np.array([v]), box).min() > 0.5  # ... clear of the box ...
    assert min(2.0 - abs(v[0]), 2.0 - abs(v[1])) > 0.5  # ... and of the walls
    assert v[0] > 0.5 and abs(v[1]) > 0.5  # beside the box, with a view behind it
    assert plan_path(grid, (0.0, 0.0), v, 0.5) is not None


def test_vantage_point_none_when_every_free_place_was_looked_from():
    grid = OccupancyGrid()
    for yaw in (0.0, 2.1, -2.1) * 2:
        scan(grid, (0.0, 0.0, yaw), ROOM)
    looked = [(x, y) for x in (-1.0, 0.0, 1.0) for y in (-1.0, 0.0, 1.0)]
    assert vantage_point(grid, (0.0, 0.0), looked, clearance_m=0.5, min_novelty_m=0.8) is None
    far = vantage_point(grid, (0.0, 0.0), looked[:1], clearance_m=0.5)
    assert far is not None and float(np.hypot(*far)) >= 0.8


def test_plan_gives_up_past_max_expansions():
    grid = grid_with([(-0.5, -0.75, 0.5, 0.75)])
    assert plan_path(grid, (-2.5, 0.0), (2.5, 0.0), clearance_m=0.3, max_expansions=1000) is None


def test_plan_through_a_passage_one_cell_wide():
    # Obstacle centres at y = -0.025 and y = 0.675: only the row of centre 0.325 is more than
    # the clearance from both, narrower than the 0.1 m blocks the search tries first.
    lower, upper = (-0.1, -6.0, 0.1, 0.0), (-0.1, 0.65, 0.1, 6.0)
    grid = grid_with([lower, upper])
    path = plan_path(grid, (-2.0, 0.0), (2.0, 0.5), clearance_m=0.3)
    assert path is not None
    pts = samples(path)
    near = np.abs(pts[:, 0]) < 0.05
    assert near.any() and np.all(np.abs(pts[near, 1] - 0.325) <= 0.025)
    assert min(box_distance(pts, lower).min(), box_distance(pts, upper).min()) >= 0.3 - TOL_M
    # A little narrower and it is closed.
    grid = grid_with([lower, (-0.1, 0.6, 0.1, 6.0)])
    assert plan_path(grid, (-2.0, 0.0), (2.0, 0.5), clearance_m=0.3) is None


def test_occupied_near_segment_finds_what_stands_in_a_corridor():
    from services.servo.mapping import OccupancyGrid

    grid = OccupancyGrid()
    grid.logodds[grid.cell((1.0, 0.3))] = 3.0
    assert grid.occupied_near_segment((0.0, 0.0), (2.0, 0.0), 0.35)
    assert not grid.occupied_near_segment((0.0, 0.0), (2.0, 0.0), 0.25)
    assert not grid.occupied_near_segment((1.5, 0.0), (3.0, 0.0), 0.35)  # beyond its end
    assert not OccupancyGrid().occupied_near_segment((0.0, 0.0), (2.0, 0.0), 1.0)


# --- scan matching ------------------------------------------------------------------------------

ROOM_BOXES = [(-2.05, -2.5, -2.0, 2.5), (2.0, -2.5, 2.05, 2.5), (-2.0, -2.55, 2.0, -2.5),
              (-2.0, 2.5, 2.0, 2.55), (0.5, 0.5, 1.0, 0.9)]
"""A 4 x 5 m room with 5 cm walls and a box."""


def compose(a, d):
    """Pose ``a`` moved by ``d`` (in a's frame)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * d[0] - s * d[1], a[1] + s * d[0] + c * d[1], a[2] + d[2])


def relative(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy, math.remainder(b[2] - a[2], 2 * math.pi))


def room_map(rng, pose=(0.0, 0.0, 0.0)):
    grid = OccupancyGrid()
    for yaw in np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False):
        p = (pose[0], pose[1], float(yaw))
        grid.integrate_scan(p, SENSOR_XY_BASE_M, ANGLES_RAD,
                            cast_scan(p, ROOM_BOXES) + rng.normal(0.0, 0.01, ANGLES_RAD.size),
                            RANGE_MAX_M)
    return grid


@pytest.mark.parametrize("truth", [(0.3, -0.2, 0.4), (-1.0, 1.0, 2.5), (1.2, -1.5, -2.0)])
@pytest.mark.parametrize("off", [(0.05, -0.03, math.radians(2.0)), (0.0, 0.0, 0.0),
                                 (-0.04, 0.04, math.radians(-1.5))])
def test_match_scan_finds_the_pose_a_scan_was_taken_at(truth, off):
    from services.servo.mapping import match_scan

    rng = np.random.default_rng(1)
    grid = room_map(rng)
    ranges = cast_scan(truth, ROOM_BOXES) + rng.normal(0.0, 0.01, ANGLES_RAD.size)
    guess = tuple(t + o for t, o in zip(truth, off, strict=True))
    got = match_scan(grid, guess, SENSOR_XY_BASE_M, ANGLES_RAD, ranges, RANGE_MAX_M)
    assert got is not None
    assert math.hypot(got[0] - truth[0], got[1] - truth[1]) < 0.03
    assert abs(math.degrees(math.remainder(got[2] - truth[2], 2 * math.pi))) < 1.0


def test_match_scan_refuses_what_it_cannot_fit():
    from services.servo.mapping import match_scan

    rng = np.random.default_rng(2)
    ranges = cast_scan((0.0, 0.0, 0.0), ROOM_BOXES)
    assert match_scan(OccupancyGrid(), (0.0, 0.0, 0.0), SENSOR_XY_BASE_M, ANGLES_RAD, ranges,
                      RANGE_MAX_M) is None  # nothing mapped yet
    grid = room_map(rng)
    other_room = [(-3.05, -1.5, -3.0, 1.5), (0.8, -1.5, 0.85, 1.5), (-3.0, -1.55, 0.8, -1.5),
                  (-3.0, 1.5, 0.8, 1.55)]
    assert match_scan(grid, (0.0, 0.0, 0.0), SENSOR_XY_BASE_M, ANGLES_RAD,
                      cast_scan((0.0, 0.0, 0.0), other_room), RANGE_MAX_M) is None
    assert match_scan(grid, (0.0, 0.0, 0.0), SENSOR_XY_BASE_M, ANGLES_RAD,
                      np.zeros(ANGLES_RAD.size), RANGE_MAX_M) is None  # no return at all
    # A guess far off (0.4 m) is no small drift to correct: refused, not jumped to.
    assert match_scan(grid, (0.4, 0.0, 0.0), SENSOR_XY_BASE_M, ANGLES_RAD, ranges,
                      RANGE_MAX_M) is None


@pytest.mark.parametrize("yaw_scale", [1.03, 0.97])
def test_matching_every_scan_holds_the_pose_where_odometry_drifts(yaw_scale):
    """A base that turns, drives and turns again with odometry 3 % off in yaw and 1 % in
    distance: odometry ends degrees off; the pose corrected scan by scan stays within a degree
    and a few centimetres of the truth, the map built at it."""
    from services.servo.mapping import match_scan

    rng = np.random.default_rng(3)
    truth = [(0.0, 0.0, 0.0)]
    for n, step in [(140, (0.0, 0.0, 0.045)), (40, (0.025, 0.0, 0.0)), (70, (0.0, 0.0, -0.045)),
                    (50, (0.025, 0.0, 0.0)), (140, (0.0, 0.0, 0.045)), (30, (0.025, 0.0, 0.0))]:
        for _ in range(n):
            truth.append(compose(truth[-1], step))
    grid, est, odom = OccupancyGrid(), truth[0], truth[0]
    for k, pose in enumerate(truth):
        if k:
            d = relative(truth[k - 1], pose)
            d = (1.01 * d[0], 1.01 * d[1], yaw_scale * d[2])
            odom, est = compose(odom, d), compose(est, d)
        ranges = cast_scan(pose, ROOM_BOXES) + rng.normal(0.0, 0.01, ANGLES_RAD.size)
        got = match_scan(grid, est, SENSOR_XY_BASE_M, ANGLES_RAD, ranges, RANGE_MAX_M)
        est = got if got is not None else est
        grid.integrate_scan(est, SENSOR_XY_BASE_M, ANGLES_RAD, ranges, RANGE_MAX_M)
    end = truth[-1]
    assert abs(math.degrees(math.remainder(odom[2] - end[2], 2 * math.pi))) > 5.0
    assert abs(math.degrees(math.remainder(est[2] - end[2], 2 * math.pi))) < 1.0
    assert math.hypot(est[0] - end[0], est[1] - end[1]) < 0.05


def test_any_occupied_asks_the_cells_of_points():
    grid = grid_with([(1.0, 1.0, 1.2, 1.2)])
    assert grid.any_occupied(np.array([0.0, 1.1]), np.array([0.0, 1.1]))
    assert not grid.any_occupied(np.array([0.0, 0.5]), np.array([0.0, 0.5]))
    assert not grid.any_occupied(np.array([50.0]), np.array([1.1]))  # outside the grid


def test_nearest_on_segment_clamps_to_the_ends_and_takes_arrays():
    from services.servo.mapping import nearest_on_segment

    a, b = np.array([0.0, 0.0]), np.array([2.0, 0.0])
    np.testing.assert_allclose(nearest_on_segment(a, b, [1.0, 1.0]), [1.0, 0.0])
    np.testing.assert_allclose(nearest_on_segment(a, b, [[-1.0, 1.0], [3.0, -2.0]]),
                               [[0.0, 0.0], [2.0, 0.0]])
    np.testing.assert_allclose(nearest_on_segment(a, a, [5.0, 5.0]), a)  # a point: itself
