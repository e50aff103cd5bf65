"""youBot_1's local map and path planner, in its odometry frame, from its own laser only.

``OccupancyGrid`` is a log-odds occupancy grid centred on the odometry origin that the servo
feeds every laser scan with the base pose odometry gives for it (the robot knows the world only
through its sensors: no ground truth). ``plan_path`` finds a short collision-free path on it for
a round robot: 8-connected shortest path over the grid's cells with the obstacles inflated by
the robot's clearance (a Euclidean distance transform), space never seen allowed at an extra
cost, a soft cost near obstacles, then line-of-sight shortcutting to a few straight segments.

The search is Dijkstra's algorithm run by ``scipy.sparse.csgraph`` on the grid graph (compiled
code): the same optimal path as A* with an admissible heuristic, in a time that does not depend
on how much of the map is unknown (a CPython A* on 0.05 m cells took ~0.2 s when most of a
12 x 12 m map is unknown, as it is at the start of an episode). It runs on 0.1 m blocks first
and on the cells themselves only when that fails (a passage narrower than a block).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

_SOFT_MARGIN_M = 0.2
"""Beyond the clearance, a soft cost ramps down to 0 over this distance."""
_SOFT_COST_PER_M = 1.0
"""Extra cost per metre at the clearance itself (the ramp's top)."""
_ESCAPE_RADIUS_M = 0.3
"""A start inside the inflated zone may leave it through such cells within this of it (or within
clearance_m, if larger)."""
_ESCAPE_COST_PER_M = 4.0
"""Extra cost per metre in those cells, so that a path leaves the inflated zone at once."""
_COARSE_CELL_M = 0.1
"""The search runs first on blocks about this wide (falling back to the cells themselves)."""

# 8-connectivity as (d_row, d_col); the reverse of each is added when the graph is built.
_STEPS = ((0, 1), (1, 0), (1, 1), (1, -1))


OCCUPIED_LOGODDS = 0.5
"""A cell whose log-odds is above this is believed occupied."""


class OccupancyGrid:
    """Log-odds occupancy grid in the odometry frame: a square of side 2 * half_size_m centred on
    the odometry origin, cells resolution_m wide.

    ``logodds[row, col]``: row = y cell, col = x cell; cell (0, 0) has its lower-left corner at
    (-half_size_m, -half_size_m). 0 = never seen (unknown), > 0 occupied, < 0 free.
    """

    def __init__(self, resolution_m: float = 0.05, half_size_m: float = 6.0,
                 hit_logodds: float = 0.85, miss_logodds: float = -0.4,
                 clamp_logodds: float = 4.0) -> None:
        if resolution_m <= 0.0 or half_size_m <= 0.0:
            raise ValueError("resolution_m and half_size_m must be positive")
        self.resolution_m = float(resolution_m)
        self.half_size_m = float(half_size_m)
        self.hit_logodds = float(hit_logodds)
        self.miss_logodds = float(miss_logodds)
        self.clamp_logodds = float(clamp_logodds)
        self.n = max(1, int(round(2.0 * self.half_size_m / self.resolution_m)))
        self.logodds = np.zeros((self.n, self.n), dtype=np.float32)
        centres = -self.half_size_m + (np.arange(self.n) + 0.5) * self.resolution_m
        self._centres_m = centres  # x of column i = y of row i

    # --- geometry ---------------------------------------------------------------------------

    def _index(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray]:
        """(rows, cols, inside) of odometry points (arrays of any one shape)."""
        cols = np.floor((x_m + self.half_size_m) / self.resolution_m).astype(np.int64)
        rows = np.floor((y_m + self.half_size_m) / self.resolution_m).astype(np.int64)
        inside = (rows >= 0) & (rows < self.n) & (cols >= 0) & (cols < self.n)
        return rows, cols, inside

    def cell(self, xy_m) -> tuple[int, int] | None:
        """(row, col) of the cell holding an odometry point (m), None outside the grid."""
        x, y = float(xy_m[0]), float(xy_m[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            return None
        col = math.floor((x + self.half_size_m) / self.resolution_m)
        row = math.floor((y + self.half_size_m) / self.resolution_m)
        if 0 <= row < self.n and 0 <= col < self.n:
            return int(row), int(col)
        return None

    def centre_m(self, row: int, col: int) -> np.ndarray:
        """Odometry xy (m) of a cell's centre."""
        return np.array([-self.half_size_m + (col + 0.5) * self.resolution_m,
                         -self.half_size_m + (row + 0.5) * self.resolution_m])

    # --- updates ----------------------------------------------------------------------------

    def integrate_scan(self, pose_xy_yaw: tuple[float, float, float], sensor_xy_base_m,
                       angles_rad: np.ndarray, ranges_m: np.ndarray, range_max_m: float,
                       range_min_m: float = 0.08) -> None:
        """One laser scan taken at the base pose pose_xy_yaw (odometry frame), the sensor at
        sensor_xy_base_m in base_link, beams at angles_rad (CCW from the base's +x) with
        ranges_m. A range of 0 or >= range_max_m means no return within range: the beam's cells
        out to range_max_m are free (miss), none hit. A range below range_min_m is the robot's
        own body: ignored. A valid return: the cells along the beam before it get a miss, the
        cell of the return a hit. Each cell gets at most one update per scan (a hit wins over a
        miss in the same scan). Values are clamped to +-clamp_logodds. Vectorised with numpy
        (683 beams, ~5.6 m range, at 10 Hz: keep it well under 10 ms per scan).

        A NaN range is ignored; +inf counts as no return. Beams are traced by sampling every
        half cell; cells outside the grid are skipped.
        """
        x, y, yaw = (float(v) for v in pose_xy_yaw)
        c, s = math.cos(yaw), math.sin(yaw)
        sx, sy = float(sensor_xy_base_m[0]), float(sensor_xy_base_m[1])
        ox, oy = x + c * sx - s * sy, y + s * sx + c * sy
        angles = np.asarray(angles_rad, dtype=np.float64).ravel() + yaw
        ranges = np.asarray(ranges_m, dtype=np.float64).ravel()
        if angles.shape != ranges.shape:
            raise ValueError("angles_rad and ranges_m differ in length")
        range_max = float(range_max_m)
        with np.errstate(invalid="ignore"):
            no_return = (ranges == 0.0) | (ranges >= range_max)
            valid = ~no_return & (ranges >= range_min_m)  # NaN fails every comparison
        free_len = np.where(valid, ranges, np.where(no_return, range_max, 0.0))
        traced = free_len > 0.0
        if not traced.any():
            return
        # Sample every beam each half cell, in cell units (float32: ~1 ms for 683 x 224).
        size = self.n * self.n
        lengths = free_len[traced].astype(np.float32)
        ux = (np.cos(angles[traced]) / self.resolution_m).astype(np.float32)
        uy = (np.sin(angles[traced]) / self.resolution_m).astype(np.float32)
        dist = np.arange(0.0, float(lengths.max()), 0.5 * self.resolution_m, dtype=np.float32)
        fx = dist[None, :] * ux[:, None]
        fx += np.float32((ox + self.half_size_m) / self.resolution_m)
        fy = dist[None, :] * uy[:, None]
        fy += np.float32((oy + self.half_size_m) / self.resolution_m)
        ok = dist[None, :] < lengths[:, None]  # misses strictly before the return
        ok &= fx >= 0.0
        ok &= fx < self.n
        ok &= fy >= 0.0
        ok &= fy < self.n
        flat = fy.astype(np.int32)
        flat *= self.n
        flat += fx.astype(np.int32)
        flat[~ok] = size  # a spare slot for the samples that do not count
        miss = np.zeros(size + 1, dtype=bool)
        miss[flat.ravel()] = True
        miss = miss[:size]

        hit = np.zeros(size, dtype=bool)
        ends = ranges[valid]
        ang = angles[valid]
        if ends.size:
            rows, cols, inside = self._index(ox + ends * np.cos(ang), oy + ends * np.sin(ang))
            hit[rows[inside] * self.n + cols[inside]] = True
        miss &= ~hit

        cells = self.logodds.reshape(-1)
        cells[miss] += np.float32(self.miss_logodds)
        cells[hit] += np.float32(self.hit_logodds)
        np.clip(self.logodds, -self.clamp_logodds, self.clamp_logodds, out=self.logodds)

    # --- queries ----------------------------------------------------------------------------

    def occupied(self, threshold_logodds: float = OCCUPIED_LOGODDS) -> np.ndarray:
        """Bool (n, n): cells believed occupied (log-odds above the threshold)."""
        return self.logodds > threshold_logodds

    def free(self, threshold_logodds: float = -0.5) -> np.ndarray:
        """Bool (n, n): cells seen free (log-odds below the threshold)."""
        return self.logodds < threshold_logodds

    def any_occupied(self, x_m, y_m) -> bool:
        """Whether any of the odometry points (arrays of one shape, m) lies in an occupied
        cell (points outside the grid count as not)."""
        rows, cols, inside = self._index(np.asarray(x_m, float), np.asarray(y_m, float))
        return bool(self.occupied()[rows[inside], cols[inside]].any())

    def mark_disc(self, centre_xy_m, radius_m: float) -> np.ndarray:
        """A boolean (n, n) mask of the cells within radius_m of an odometry point (for the
        caller to add as an obstacle, e.g. the partner's footprint it knows from a QR code).

        A cell is in when its centre is within radius_m of the point; the cell holding the point
        is always in (so a tiny disc still marks something).
        """
        cx, cy = float(centre_xy_m[0]), float(centre_xy_m[1])
        dx2 = (self._centres_m - cx) ** 2
        dy2 = (self._centres_m - cy) ** 2
        mask = dy2[:, None] + dx2[None, :] <= float(radius_m) ** 2
        here = self.cell((cx, cy))
        if here is not None:
            mask[here] = True
        return mask

    def occupied_within(self, centre_xy_m, radius_m: float) -> np.ndarray:
        """The centres (odometry frame, m, (N, 2)) of the occupied cells whose centre lies
        within ``radius_m`` of an odometry point."""
        cx, cy, r = float(centre_xy_m[0]), float(centre_xy_m[1]), float(radius_m)
        lo = np.floor((np.array([cy, cx]) - r + self.half_size_m) / self.resolution_m)
        hi = np.floor((np.array([cy, cx]) + r + self.half_size_m) / self.resolution_m) + 1
        r0, c0 = (int(v) for v in np.clip(lo, 0, self.n))
        r1, c1 = (int(v) for v in np.clip(hi, 0, self.n))
        rows, cols = np.nonzero(self.logodds[r0:r1, c0:c1] > OCCUPIED_LOGODDS)
        p = np.stack([self._centres_m[cols + c0], self._centres_m[rows + r0]], axis=1)
        return p[np.hypot(p[:, 0] - cx, p[:, 1] - cy) <= r]

    def occupied_near_segment(self, a_xy_m, b_xy_m, half_width_m: float) -> bool:
        """Whether any occupied cell's centre lies within ``half_width_m`` of the segment a-b
        (odometry frame): something stands in that corridor."""
        rows, cols = np.nonzero(self.occupied())
        if not rows.size:
            return False
        p = np.stack([self._centres_m[cols], self._centres_m[rows]], axis=1)
        dist = np.linalg.norm(p - nearest_on_segment(a_xy_m, b_xy_m, p), axis=-1)
        return bool((dist < half_width_m).any())


def nearest_on_segment(a_xy_m, b_xy_m, points_xy_m) -> np.ndarray:
    """The nearest point of the segment a-b to each point (2-D, one frame; a point, or an
    (N, 2) array of them): a itself for a segment shorter than 1e-6 m."""
    a, b = np.asarray(a_xy_m, float), np.asarray(b_xy_m, float)
    p = np.asarray(points_xy_m, float)
    d = b - a
    n2 = float(d @ d)
    t = np.zeros(p.shape[:-1]) if n2 < 1e-12 else np.clip((p - a) @ d / n2, 0.0, 1.0)
    return a + t[..., None] * d


# --- planning -------------------------------------------------------------------------------


def plan_path(grid: OccupancyGrid, start_xy_m, goal_xy_m, clearance_m: float,
              extra_obstacles: np.ndarray | None = None,
              unknown_cost: float = 0.5, max_expansions: int = 200_000,
              goal_clearance_m: float | None = None) -> list[np.ndarray] | None:
    """A shortest collision-free path from start to goal (odometry frame, m) for a round robot
    of radius clearance_m, or None.

    Obstacles = grid.occupied() OR extra_obstacles, inflated by clearance_m: a cell is blocked
    when its centre is within clearance_m of an obstacle cell's centre (Euclidean distance
    transform). Cells never seen (neither occupied nor free) are allowed at an extra cost of
    unknown_cost per metre; within 0.2 m beyond the clearance a soft cost (1 per metre at the
    clearance, ramping down to 0) keeps a margin where there is room. A start inside the
    inflated zone (the robot near a wall) may leave it: blocked cells that are not obstacle
    cells are allowed within max(0.3 m, clearance_m) of the start, in the connected region of
    such cells around it, at a high cost; the start cell itself is always allowed. With
    ``goal_clearance_m`` (less than clearance_m), a goal inside the inflated zone but at least
    that far from every obstacle is reached the same way, through the cells near it that keep
    that distance (a goal estimate that wobbles at a wall's clearance).

    The search is 8-connected (no diagonal step past a corner of a disallowed cell), each step
    costing its length times the mean of its two cells' costs per metre; it runs on 0.1 m
    blocks (all their cells allowed) first, on the cells when that finds no path whose
    shortcut segments all pass the check on the cells. The result is the waypoints from start
    to goal, simplified by line-of-sight shortcutting (each straight segment stays in allowed
    cells), the first being start_xy_m itself and the last goal_xy_m itself. None when the
    start or the goal is out of the grid, the goal is blocked (within clearance_m of an
    obstacle, or goal_clearance_m where given), the goal is unreachable (also from a start on
    an obstacle cell walled in by others), or the region the search would have to cover (the
    allowed cells connected to the start) holds more than max_expansions cells.
    """
    n, res = grid.n, grid.resolution_m
    start_rc = grid.cell(start_xy_m)
    goal_rc = grid.cell(goal_xy_m)
    if start_rc is None or goal_rc is None:
        return None
    start_xy = np.array([float(start_xy_m[0]), float(start_xy_m[1])])
    goal_xy = np.array([float(goal_xy_m[0]), float(goal_xy_m[1])])

    occupied = grid.occupied()
    obstacles = occupied.copy()
    if extra_obstacles is not None:
        extra = np.asarray(extra_obstacles, dtype=bool)
        if extra.shape != obstacles.shape:
            raise ValueError(f"extra_obstacles has shape {extra.shape}, the grid {obstacles.shape}")
        obstacles |= extra
    if obstacles.any():
        dist_m = ndimage.distance_transform_edt(~obstacles) * res
    else:
        dist_m = np.full((n, n), np.inf)
    blocked = dist_m <= clearance_m + 1e-9
    goal_clear_m = clearance_m if goal_clearance_m is None else min(goal_clearance_m,
                                                                     clearance_m)
    if blocked[goal_rc] and dist_m[goal_rc] <= goal_clear_m + 1e-9:
        return None

    cost = 1.0 + unknown_cost * (~occupied & ~grid.free() & ~obstacles)
    ramp = 1.0 - (dist_m - clearance_m) / _SOFT_MARGIN_M
    cost += _SOFT_COST_PER_M * np.clip(np.where(blocked, 0.0, ramp), 0.0, 1.0)
    allowed = ~blocked
    if blocked[start_rc]:
        escape = _escape_region(grid, blocked & ~obstacles, start_rc,
                                max(_ESCAPE_RADIUS_M, clearance_m))
        allowed |= escape
        cost += (_SOFT_COST_PER_M + _ESCAPE_COST_PER_M) * escape
    if blocked[goal_rc]:  # a goal near a wall: reached through the cells near it that the
        # base's own body fits in
        near_goal = _escape_region(grid, blocked & (dist_m > goal_clear_m + 1e-9), goal_rc,
                                   clearance_m)
        allowed |= near_goal
        cost += (_SOFT_COST_PER_M + _ESCAPE_COST_PER_M) * near_goal

    if start_rc == goal_rc:
        return [start_xy, goal_xy]
    labels, _ = ndimage.label(allowed, structure=np.ones((3, 3), dtype=bool))
    region = labels == labels[start_rc]
    if labels[goal_rc] != labels[start_rc] or int(region.sum()) > max_expansions:
        return None
    allowed &= region  # the search never needs the rest

    # Search on 2 x 2 blocks first (a block is allowed when all its cells are): 4 times fewer
    # nodes. Its path only counts when every shortcut segment passes the check on the cells
    # themselves; else (a passage narrower than a block, a start or goal whose block is partly
    # blocked) the search runs again on the cells.
    factor = max(1, int(round(_COARSE_CELL_M / res)))
    if factor > 1:
        path = _search(grid, allowed, cost, start_rc, goal_rc, start_xy, goal_xy, factor)
        if path is not None:
            return path
    return _search(grid, allowed, cost, start_rc, goal_rc, start_xy, goal_xy, 1)


VANTAGE_LATTICE_M = 0.25
"""Vantage points are chosen among cell centres this far apart."""
VANTAGE_TRIES = 12
"""How many of the best vantage points are checked for a path before giving up."""


def vantage_point(grid: OccupancyGrid, here_xy_m, looked_from_xy_m, clearance_m: float,
                  min_novelty_m: float = 0.8, novelty_cap_m: float = 2.0,
                  distance_weight: float = 0.25, unknown_radius_m: float = 1.5
                  ) -> np.ndarray | None:
    """Where to look round from next (odometry frame, m), exploring the least-seen free space:
    a cell seen free, more than ``clearance_m`` from every occupied cell and reachable by
    :func:`plan_path`, as new as can be: its score is its distance to the nearest point
    already looked from (``novelty``, capped at ``novelty_cap_m``), plus the share of
    never-seen cells within ``unknown_radius_m`` (what a look from there could show), less
    ``distance_weight`` per metre from ``here``. None when no such cell is at least
    ``min_novelty_m`` from every point looked from (the free space is seen: nothing new to
    look from), or none of the ``VANTAGE_TRIES`` best has a path."""
    free, occupied = grid.free(), grid.occupied()
    if occupied.any():
        dist_m = ndimage.distance_transform_edt(~occupied) * grid.resolution_m
    else:
        dist_m = np.full(free.shape, np.inf)
    step = max(1, int(round(VANTAGE_LATTICE_M / grid.resolution_m)))
    rows, cols = np.nonzero(free & (dist_m > clearance_m))
    keep = (rows % step == 0) & (cols % step == 0)
    rows, cols = rows[keep], cols[keep]
    if not rows.size:
        return None
    pts = np.stack([grid._centres_m[cols], grid._centres_m[rows]], axis=1)
    here = np.asarray(here_xy_m, float)[:2]
    looked = np.asarray(list(looked_from_xy_m) or [here], float).reshape(-1, 2)
    novelty = np.min(np.linalg.norm(pts[:, None, :] - looked[None, :, :], axis=2), axis=1)
    ok = novelty >= min_novelty_m
    if not ok.any():
        return None
    pts, novelty, rows, cols = pts[ok], novelty[ok], rows[ok], cols[ok]
    r = max(1, int(round(unknown_radius_m / grid.resolution_m)))
    unknown = (~free & ~occupied).astype(np.float32)
    share = ndimage.uniform_filter(unknown, size=2 * r + 1, mode="constant", cval=1.0)[rows, cols]
    score = np.minimum(novelty, novelty_cap_m) + share \
        - distance_weight * np.linalg.norm(pts - here, axis=1)
    for i in np.argsort(-score)[:VANTAGE_TRIES]:
        if plan_path(grid, here, pts[i], clearance_m) is not None:
            return pts[i]
    return None


def _search(grid: OccupancyGrid, allowed: np.ndarray, cost: np.ndarray,
            start_rc: tuple[int, int], goal_rc: tuple[int, int], start_xy: np.ndarray,
            goal_xy: np.ndarray, factor: int) -> list[np.ndarray] | None:
    """Dijkstra from the start on blocks of factor x factor cells, then shortcutting checked on
    the cells. None when there is no path, or (factor > 1) a segment fails the check."""
    n, res = grid.n, grid.resolution_m
    if factor == 1:
        blocks_ok, blocks_cost = allowed.copy(), cost
    else:
        nb = -(-n // factor)
        pad = ((0, nb * factor - n), (0, nb * factor - n))
        blocks_ok = np.pad(allowed, pad).reshape(nb, factor, nb, factor).all(axis=(1, 3))
        blocks_cost = np.pad(cost, pad, constant_values=1.0).reshape(
            nb, factor, nb, factor).mean(axis=(1, 3))
    s_rc = (start_rc[0] // factor, start_rc[1] // factor)
    g_rc = (goal_rc[0] // factor, goal_rc[1] // factor)
    if s_rc == g_rc:
        pts = np.stack([start_xy, goal_xy])
    else:
        blocks_ok[s_rc] = blocks_ok[g_rc] = True  # both cells themselves are allowed
        graph, width = _grid_graph(blocks_ok, blocks_cost, res * factor)
        start_i = (s_rc[0] + 1) * width + s_rc[1] + 1
        goal_i = (g_rc[0] + 1) * width + g_rc[1] + 1
        _, pred = dijkstra(graph, directed=True, indices=start_i, return_predecessors=True)
        if pred[goal_i] < 0:
            return None
        chain = [goal_i]
        while chain[-1] != start_i:
            chain.append(int(pred[chain[-1]]))
        nodes = np.array(chain[::-1])
        rows, cols = nodes // width - 1, nodes % width - 1
        # Keep the ends and the turns: the rest lie on straight runs between them.
        step = np.diff(nodes)
        keep = np.concatenate([[0], np.nonzero(step[1:] != step[:-1])[0] + 1, [len(nodes) - 1]])
        centre = -grid.half_size_m + 0.5 * factor * res
        pts = np.stack([centre + cols[keep] * factor * res, centre + rows[keep] * factor * res],
                       axis=1)
        pts[0], pts[-1] = start_xy, goal_xy
    return _shortcut(grid, allowed, pts, strict=factor > 1)


def _escape_region(grid: OccupancyGrid, passable: np.ndarray, start_rc: tuple[int, int],
                   radius_m: float) -> np.ndarray:
    """Cells of ``passable`` within radius_m of the start cell, 8-connected to it."""
    row, col = start_rc
    near = grid.mark_disc(grid.centre_m(row, col), radius_m) & passable
    near[start_rc] = True
    labels, _ = ndimage.label(near, structure=np.ones((3, 3), dtype=bool))
    return labels == labels[start_rc]


def _grid_graph(allowed: np.ndarray, cost: np.ndarray, res: float) -> tuple[csr_matrix, int]:
    """The 8-connected graph of the allowed cells as a CSR matrix (both directions of every
    step), and the width of its node numbering: node = (row + 1) * width + col + 1, the grid
    padded by a ring of disallowed cells so that every neighbour is an offset away. Built in
    node order, so no sort is needed."""
    n_rows, n_cols = allowed.shape
    width = n_cols + 2
    size = (n_rows + 2) * width
    pad_a = np.zeros((n_rows + 2, width), dtype=bool)
    pad_a[1:-1, 1:-1] = allowed
    pad_c = np.ones((n_rows + 2, width))
    pad_c[1:-1, 1:-1] = cost
    pad_a, pad_c = pad_a.reshape(-1), pad_c.reshape(-1)
    lo, hi = width + 1, size - width - 1  # every allowed node lies in [lo, hi)
    here_a, here_c = pad_a[lo:hi], pad_c[lo:hi]
    m = hi - lo
    ok = np.empty((m, 8), dtype=bool)
    data = np.empty((m, 8))
    indices = np.empty((m, 8), dtype=np.int32)
    nodes = np.arange(lo, hi, dtype=np.int32)
    k = 0
    for dr0, dc0 in _STEPS:
        for dr, dc in ((dr0, dc0), (-dr0, -dc0)):
            off = dr * width + dc
            col = pad_a[lo + off:hi + off] & here_a
            if dr and dc:  # no corner cutting
                col &= pad_a[lo + dr * width:hi + dr * width] & pad_a[lo + dc:hi + dc]
            ok[:, k] = col
            np.add(here_c, pad_c[lo + off:hi + off], out=data[:, k])
            data[:, k] *= 0.5 * res * math.hypot(dr, dc)
            np.add(nodes, off, out=indices[:, k])
            k += 1
    indptr = np.zeros(size + 1, dtype=np.int32)
    np.cumsum(ok.sum(axis=1), out=indptr[lo + 1:hi + 1])
    indptr[hi + 1:] = indptr[hi]
    return csr_matrix((data[ok], indices[ok], indptr), shape=(size, size)), width


def _shortcut(grid: OccupancyGrid, allowed: np.ndarray, pts: np.ndarray,
              strict: bool) -> list[np.ndarray] | None:
    """Line-of-sight shortcutting: from each waypoint, on to the farthest of the later ones that
    a straight segment through allowed cells (sampled every third of a cell) reaches. When none
    does: None if strict, else the next one (consecutive cells of a search on the cells)."""
    n = grid.n
    step = grid.resolution_m / 3.0
    out = [pts[0]]
    i = 0
    while i < len(pts) - 1:
        seg = pts[i + 1:] - pts[i]
        lengths = np.hypot(seg[:, 0], seg[:, 1])
        samples = max(2, int(math.ceil(float(lengths.max()) / step)) + 1)
        t = np.linspace(0.0, 1.0, samples)[:, None, None]
        xy = pts[i] + t * seg[None, :, :]
        r, c, inside = grid._index(xy[..., 0], xy[..., 1])
        clear = inside & allowed[np.clip(r, 0, n - 1), np.clip(c, 0, n - 1)]
        visible = np.nonzero(clear.all(axis=0))[0]
        if visible.size:
            i += 1 + int(visible[-1])
        elif strict:
            return None
        else:
            i += 1
        out.append(pts[i])
    return [np.array(p, dtype=float) for p in out]


# --- localisation -----------------------------------------------------------------------------

MATCH_MIN_CELLS = 150
"""The grid needs at least this many occupied cells before a scan is matched against it."""
MATCH_INLIER_M = 0.15
"""A return counts towards the fit when it lies within this of an occupied cell (at the pose
being refined); farther ones (something new, or unseen before) are left out."""
MATCH_FINE_INLIER_M = 0.05
"""... and within this in the fit's second half (a wall's stretch newly in view beyond its mapped
end, or a box's new face beside its mapped corner, must not drag the pose along)."""
MATCH_MIN_INLIER_FRACTION = 0.6
"""The fit is used only when at least this share of the scan's returns are inliers ..."""
MATCH_MIN_INLIERS = 40
"""... and at least this many."""
MATCH_MAX_STEP_M = 0.1
MATCH_MAX_STEP_RAD = math.radians(3.0)
"""A correction larger than this in one scan is refused (a bad fit, not odometry's drift:
between two scans at 10 Hz the base turns at most ~0.1 rad, and odometry's error is a few
per cent of that)."""
_MATCH_SIGMA_M = 0.02
"""The fit's weight of one return (its distance to the nearest occupied cell's centre, m) ..."""
_PRIOR_SIGMA_M = 0.05
_PRIOR_SIGMA_RAD = math.radians(1.0)
"""... against the prediction's (odometry's step since the last scan): where the scan alone
does not fix the pose (one straight wall), the prediction does."""


def match_scan(grid: OccupancyGrid, pose_xy_yaw: tuple[float, float, float], sensor_xy_base_m,
               angles_rad: np.ndarray, ranges_m: np.ndarray, range_max_m: float,
               range_min_m: float = 0.08, iterations: int = 8
               ) -> tuple[float, float, float] | None:
    """The base pose (grid frame) near ``pose_xy_yaw`` (the prediction: odometry's) at which
    the scan's returns best fit the grid's occupied cells, or None when the grid holds too
    little to match against or the fit is poor (too few returns near occupied cells, or a
    correction beyond ``MATCH_MAX_STEP_*``).

    A likelihood-field fit: the distance from each return to the nearest occupied cell's
    centre (a Euclidean distance transform, interpolated), minimised by Gauss-Newton over
    (x, y, yaw) with a prior on the prediction, inliers (within ``MATCH_INLIER_M``) only.
    Matching every scan before it goes into the grid keeps the grid and the pose
    consistent: odometry's slow drift (wheel radii, the rollers' slip when turning) is
    corrected scan by scan instead of smearing the map.
    """
    occupied = grid.occupied()
    if int(occupied.sum()) < MATCH_MIN_CELLS:
        return None
    res = grid.resolution_m
    # The distance to the nearest occupied cell's edge (its centre's less half a cell, at least
    # 0): a return anywhere in an occupied cell fits, so the cells' quantisation (a wall on a
    # cell boundary lies half a cell from the centres) does not pull the pose.
    field = np.maximum(ndimage.distance_transform_edt(~occupied) * res - 0.5 * res, 0.0)
    grad_r, grad_c = np.gradient(field, res)
    ranges = np.asarray(ranges_m, dtype=np.float64).ravel()
    angles = np.asarray(angles_rad, dtype=np.float64).ravel()
    with np.errstate(invalid="ignore"):
        valid = (ranges >= range_min_m) & (ranges < float(range_max_m)) & (ranges > 0.0)
    if int(valid.sum()) < MATCH_MIN_INLIERS:
        return None
    sx, sy = float(sensor_xy_base_m[0]), float(sensor_xy_base_m[1])
    px = sx + ranges[valid] * np.cos(angles[valid])  # the returns in base_link
    py = sy + ranges[valid] * np.sin(angles[valid])
    prior = np.array([_PRIOR_SIGMA_M, _PRIOR_SIGMA_M, _PRIOR_SIGMA_RAD]) ** -2
    x0 = np.array([float(v) for v in pose_xy_yaw])
    est = x0.copy()
    inliers = np.zeros(px.shape, dtype=bool)
    for k in range(iterations):
        gate = MATCH_INLIER_M if k < iterations // 2 else MATCH_FINE_INLIER_M
        c, s = math.cos(est[2]), math.sin(est[2])
        wx, wy = est[0] + c * px - s * py, est[1] + s * px + c * py
        coords = np.stack([(wy + grid.half_size_m) / res - 0.5,
                           (wx + grid.half_size_m) / res - 0.5])
        d = ndimage.map_coordinates(field, coords, order=1, mode="nearest")
        gx = ndimage.map_coordinates(grad_c, coords, order=1, mode="nearest")
        gy = ndimage.map_coordinates(grad_r, coords, order=1, mode="nearest")
        inside = (coords[0] >= 0) & (coords[0] <= grid.n - 1) & (coords[1] >= 0) & (
            coords[1] <= grid.n - 1)
        inliers = inside & (d < gate)
        if int(inliers.sum()) < MATCH_MIN_INLIERS:
            return None
        # d(world point)/d(yaw) = (-(s px + c py), c px - s py)
        j_yaw = gx * -(s * px + c * py) + gy * (c * px - s * py)
        jac = np.stack([gx, gy, j_yaw], axis=1)[inliers]
        r = d[inliers]
        w = 1.0 / (1.0 + (r / _MATCH_SIGMA_M) ** 2) / _MATCH_SIGMA_M ** 2  # Cauchy weights
        h = (jac * w[:, None]).T @ jac + np.diag(prior)
        g = jac.T @ (w * r) + prior * (est - x0)
        est = est + np.linalg.solve(h, -g)
    if inliers.sum() < MATCH_MIN_INLIER_FRACTION * px.size:
        return None
    if math.hypot(est[0] - x0[0], est[1] - x0[1]) > MATCH_MAX_STEP_M or abs(
            math.remainder(est[2] - x0[2], 2 * math.pi)) > MATCH_MAX_STEP_RAD:
        return None
    return float(est[0]), float(est[1]), math.remainder(float(est[2]), 2 * math.pi)
