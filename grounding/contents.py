"""Reading a deep container's contents where a camera sees its floor, and saying so where none does.

A cup's particles lie at the bottom of a 9-cm cup (docs/grounding/observability.md): the scene
cameras look at it from too low an angle to see its floor, so the network's `empty` of a cup is a
guess there. From above (the wrist camera of an inspection, `integration.inspection`), the floor and
whatever lies on it are in plain view. This module measures that, from the cameras' depth and colour
and the container's reference image only:

- the container's colour part (`grounding.refine.find_part` around its refined centre, above the
  table plane) must start near the table (it stands there: not held, not tipped) and gives its
  footprint: the convex hull of the part's points seen from above (x, y), shrunk by `wall`;
- its *interior points* are the scene points inside that shrunk footprint, above the table plane by
  `floor` and below the part's rim (its highest points) by `below_rim`: the floor, and what lies on it;
- the floor is *seen* when those points cover at least `coverage` of the footprint's `cell` cells;
- *contents* are interior points whose colour is not the container's (`grounding.refine`'s match), or
  that rise `rise` above the floor (the interior's densest 1-mm level): contents of the container's
  own colour.

`read_contents` says "empty" (seen, at most `empty_at` foreign points), "full" (at least `full_at`),
or None (not seen, or in between). The grounder (`grounding.grounder.LearnedGrounder`) sets `empty`
of such a container to `p_full` / `p_empty` where it is read, and reports the atom *unread*
otherwise, so that the belief keeps its prediction there (`integration.belief`).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from grounding.refine import RefineConfig, _matches, colour_cells, find_part, reference_colours, table_height


@dataclass(frozen=True)
class ContentsConfig:
    types: tuple[str, ...] = ("cup",)  # containers whose contents only a view of their floor shows
    wall: float = 0.011         # m: the footprint shrunk by this (a cup's walls are 8 mm thick)
    floor: float = 0.004        # m: interior points lie this far above the table plane at least
    below_rim: float = 0.006    # m: and this far below the part's rim (its 98th-percentile height)
    cell: float = 0.005         # m: footprint cells, for the floor's coverage
    window: float = 0.07        # m: the container's part is sought this near its refined centre (x, y)
    max_width: float = 0.11     # m: a part wider (x or y) is not the container alone: not read
    rise: float = 0.003         # m: interior points this far above the interior's floor are contents too
    stands: float = 0.015       # m: a container is read only where its part starts this near the table
                                #    plane (upright on the table or a pad; not held, not tipped)
    coverage: float = 0.8       # share of the footprint's cells with an interior point: the floor is seen
    empty_at: int = 1           # at most this many foreign points: empty
    full_at: int = 4            # at least this many: full
    p_empty: float = 0.97       # the reading of `empty` where it is read empty
    p_full: float = 0.03        # and where it is read full

    def __post_init__(self):
        if min(self.wall, self.floor, self.below_rim, self.cell, self.window, self.max_width, self.rise, self.stands) <= 0 or not 0 < self.coverage <= 1:
            raise ValueError("ContentsConfig: lengths positive, 0 < coverage <= 1")
        if not 0 <= self.empty_at < self.full_at or not 0 < self.p_full < 0.5 < self.p_empty < 1:
            raise ValueError("ContentsConfig: need 0 <= empty_at < full_at and 0 < p_full < 0.5 < p_empty < 1")


@dataclass(frozen=True)
class ContentsReading:
    verdict: str | None         # "empty", "full", or None: not read
    coverage: float             # share of the footprint's cells with an interior point
    foreign: int                # interior points not of the container's colour
    interior: int               # interior points


def _inside(hull, xy: np.ndarray, margin: float) -> np.ndarray:
    """Which points (M, 2) lie inside the convex `hull` (scipy ConvexHull) by at least `margin`."""
    eq = hull.equations                     # rows (nx, ny, d): n . x + d <= 0 inside, n of unit length
    return (xy @ eq[:, :2].T + eq[:, 2] <= -margin).all(1)


def read_contents(points: np.ndarray, colours: np.ndarray, reference: np.ndarray, centre: np.ndarray,
                  table: float, config: ContentsConfig = ContentsConfig(),
                  refine: RefineConfig = RefineConfig()) -> ContentsReading:
    """What the cameras' points (`sim.cameras.scene_points`: (P, 3) world m, (P, 3) uint8 colours) show of
    the floor of the container whose reference image is `reference` (R, R, 3) uint8, refined centre
    `centre` (3,), on a table plane at height `table`."""
    from scipy.spatial import ConvexHull, QhullError
    none = ContentsReading(None, 0.0, 0, 0)
    if not np.isfinite(table) or not np.isfinite(centre).all():
        return none
    above = np.flatnonzero(points[:, 2] > table + config.floor)     # the table's own points never join the part
    palette = reference_colours(reference, refine)
    pts, cols = points[above], colours[above]
    part = find_part(pts, colour_cells(cols), palette, centre, replace(refine, window=config.window))
    if (part is None or len(part) < 8 or (np.ptp(part[:, :2], 0) > config.max_width).any()
            or np.percentile(part[:, 2], 2) > table + config.stands):
        return none
    try:
        hull = ConvexHull(part[:, :2])
    except QhullError:                      # a degenerate part (a line of points)
        return none
    rim = float(np.percentile(part[:, 2], 98))
    lo, hi = part[:, :2].min(0), part[:, :2].max(0)
    box = np.flatnonzero((pts[:, 0] >= lo[0]) & (pts[:, 0] <= hi[0]) & (pts[:, 1] >= lo[1]) & (pts[:, 1] <= hi[1])
                         & (pts[:, 2] < rim - config.below_rim))
    inner = box[_inside(hull, pts[box, :2].astype(np.float64), config.wall)]
    gx = np.arange(lo[0] + config.cell / 2, hi[0], config.cell)
    gy = np.arange(lo[1] + config.cell / 2, hi[1], config.cell)
    grid = np.stack(np.meshgrid(gx, gy, indexing="ij"), -1).reshape(-1, 2)
    grid = grid[_inside(hull, grid, config.wall)]
    if not len(grid) or not len(inner):
        return none
    covered = set(map(tuple, np.floor((pts[inner, :2] - lo) / config.cell).astype(np.int64)))
    cover = float(np.mean([tuple(k) in covered for k in np.floor((grid - lo) / config.cell).astype(np.int64)]))
    z = pts[inner, 2]
    floor = table_height(pts[inner])                  # the interior's densest 1-mm level: its floor
    foreign = ~_matches(cols[inner].astype(np.float64), palette, refine) | (z > floor + config.rise)
    count = int(foreign.sum())
    verdict = None
    if cover >= config.coverage and count <= config.empty_at:
        verdict = "empty"
    elif count >= config.full_at:
        verdict = "full"
    return ContentsReading(verdict, cover, count, len(inner))
