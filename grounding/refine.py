"""Refining where the grounder located each object, from the cameras' own depth and colour.

The learned grounder locates objects from 64-px frames to about 0.6 cm a horizontal axis (median,
p90 about 2 cm: docs/grounding/localisation.md), and left/right/front/behind compare two centres
against a 3 cm dead band (`sim.predicates.direction_excess`), so a pair near the band's edge is
decided by that error. The cameras see far finer than that: every pixel with depth is a world point
(intrinsics and extrinsics, as a real robot's calibration gives them). `refine_centres` looks, around
each located centre, for the points whose colour matches the object's reference image, keeps the
connected part (`RefineConfig.voxel` grid) that holds the matched point nearest the located centre,
and moves the centre's x and y to the middle of that part's extent (a top-down view of a box, a cup or
a bottle spans its whole footprint). The vertical stays the grounder's. Where it finds no such part,
or the part would move the centre more than `max_shift` or spans more than `max_extent` (the colour
leaks into a neighbour or the robot), it looks once more without the table's own points (those within
`table_cut` of the table plane, the most populated height of the scene's points: an object coloured like
the table merges with it) before the located centre stays. Objects of `skip_types` keep their located
centre: their colour part is not their box (a broom's handle, a drawer's front, a tap's lever), so its
middle is further from the truth than the grounder's (chosen on validation scenes by the per-kind table
of `benchmarks/grounding_localisation.py --frames`).

    points, colours = scene_points(rgb, depth, K, X_WC)          # every camera, depth in metres
    centres, moved = refine_centres(points, colours, references, located, types=types)
    parts = refine_parts(points, colours, references, located, types=types)  # + each part's extent and shape

With `stand` > 0 and types given, an object of a type that stands (`STANDS`: at least 4 cm tall at its default
size, `sim.objects.nominal_height`) whose part rises less than `stand` above the table plane (95th-percentile
height), or that has none, is sought again among the points higher than that: the search starts over from the
matched point nearest its located centre anywhere in the window (`seed` and `max_shift` then count from that
point). A blue block beside a navy pad is located on the pad and its colour part is the pad's, a flat part no
block has (docs/policy/locator_stand_errors.md; `RISE` is the height used).
Likewise an object of a type that lies flat (`FLAT`: under 0.5 cm tall, a pad, a marker) whose part was refused,
not found, or rises `stand` or more, is sought again among the points no higher than that (and above the table
plane by `FLAT_CUT`): an olive pad beside a yellow block is located on the block, a navy pad 20 cm from where it
was located is not found, and a brown pad merges with the table.

With `search` > 0, an object still without a part (the grounder located it further off than `seed`: a block
coloured like the table located 11 cm from where it stands, say) is sought in the wider window of half side
`search` among the points above the table plane: of the connected parts of its colours there with at least
`search_points` points and at most `max_extent` across, the one nearest its located centre that is not mostly
made of another object's accepted part (`search_part`).

`refine_parts` also says what was seen of each object's part (`Parts.shapes`, `SHAPE_FIELDS`: its box,
heights above the table plane, size), skipped types included: what `grounding.parts_head` reads.

It reads only the images, their calibration, the reference images and the grounder's own located
centres: no masks, no poses (those score it: `benchmarks/grounding_consistency.py --frames`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from sim.cameras import scene_points


@dataclass(frozen=True)
class RefineConfig:
    window: float = 0.2           # m: half side (x, y) of the box searched around a located centre
    height: float = 0.15          # m: its half height
    voxel: float = 0.008          # m: cell of the grid whose 26-connected matched cells make one part
    seed: float = 0.08            # m: the matched point nearest the located centre must lie this near
    max_shift: float = 0.1        # m: a refinement moving the centre further is refused
    max_extent: float = 0.45      # m: nor one whose part spans more (x or y)
    min_points: int = 5           # matched points a part needs
    angle: float = 0.05           # rad: colour directions (shading-free) this close match
    brightness: tuple[float, float] = (0.5, 2.0)  # and brightness ratios (scene / reference) within these
    background: float = 40.0      # reference pixels this far (max over channels) from its border's median are the object's
    levels: int = 16              # reference colours kept on this many levels a channel (distinct ones)
    table_cut: float = 0.004      # m: a refused part is sought again above the table plane + this (0: never)
    skip_types: tuple[str, ...] = ("broom", "drawer", "tap")  # types left as located (where types are given)
    stand: float = 0.0            # m: a standing kind's part must rise this high, else it is sought again (0: never)
    search: float = 0.0           # m: half side of the wider window an object found nowhere is sought in (0: never)
    search_points: int = 20       # matched points a part found by that search needs

    def __post_init__(self):
        positive = ("window", "height", "voxel", "seed", "max_shift", "max_extent", "angle")
        bad = [f for f in positive if not getattr(self, f) > 0] + [f for f in ("table_cut", "stand", "search")
                                                                   if not getattr(self, f) >= 0]
        if bad or min(self.min_points, self.search_points) < 1 or self.levels < 2 or not 0 < self.brightness[0] < self.brightness[1]:
            raise ValueError(f"RefineConfig: {', '.join(bad) or 'min_points, levels or brightness'} out of range")


STANDS = 0.04
"""m: types at least this tall at their default size (`sim.objects.nominal_height`) stand (`RefineConfig.stand`)."""
RISE = 0.01
"""m: how high above the table plane the colour part of an object that stands rises at least (its 95th-percentile
height): what the policy's locator asks (`RefineConfig.stand`) and the effects monitor checks. A block's own part
rises 4.4 cm or more after a slide, a pad taken for a block 0.2 cm (docs/policy/monitor_errors.md)."""


FLAT = 0.005
"""m: types less tall than this at their default size lie flat (`RefineConfig.stand`)."""
FLAT_CUT = 0.001
"""m: a flat kind sought again is sought above the table plane by this much: the table's own points lie within
half a millimetre of it (`table_height`'s 1-mm bins), a pad's top 2 mm above, so a pad coloured like the table
does not merge with it."""


def _height(kind: str) -> float:
    from sim.objects import nominal_height
    try:
        return nominal_height(kind)
    except ValueError:                          # a type no object kind has: neither standing nor flat
        return float("nan")


def stands(kind: str) -> bool:
    """Whether objects of PDDL type `kind` stand (`STANDS`); False for a type no object kind has."""
    return _height(kind) >= STANDS


def lies_flat(kind: str) -> bool:
    """Whether objects of PDDL type `kind` lie flat (`FLAT`); False for a type no object kind has."""
    return _height(kind) < FLAT


SHAPE_FIELDS = ("x_lo", "x_hi", "y_lo", "y_hi", "bottom", "top", "low", "high", "log_points", "above_table", "shift")
"""What `Parts.shapes` holds of each object's part: its horizontal box (world m), its lowest and highest
point and its 5th and 95th height percentiles above the table plane (m), log of its point count, 1 where
it was found above the table plane only (`RefineConfig.table_cut`), and how far (m, xy) the middle of
its box lies from the located centre."""


class Parts(NamedTuple):
    """What `refine_parts` found: `centres` (n, 3) refined where they could be; `extents` (n, 2, 2), the
    horizontal extent (lowest, highest x, y) of the part each centre was refined to, NaN where it stayed
    as located (skipped types too); `shapes` (n, len(SHAPE_FIELDS)) of each object's part, skipped types
    included (`_shape_part`: the accepted part, else one the tests refused but that does not span the
    table), NaN where none was found; `table`: the table plane's height (m). `refine_cached` gives the
    same fields with a leading observation axis."""
    centres: np.ndarray
    extents: np.ndarray
    shapes: np.ndarray
    table: np.ndarray | float


def reference_colours(reference: np.ndarray, config: RefineConfig = RefineConfig()) -> np.ndarray:
    """The object's colours (F, 3) float in its reference image (R, R, 3): the pixels far from the
    median of the image's border (its backdrop), distinct on `config.levels` levels a channel."""
    ref = np.asarray(reference, np.float32).reshape(-1, 3)
    square = np.asarray(reference, np.float32)
    border = np.concatenate([square[0], square[-1], square[:, 0], square[:, -1]])
    fg = ref[np.abs(ref - np.median(border, 0)).max(1) > config.background]
    n, step = config.levels, 256.0 / config.levels
    cells = np.floor(fg / step).astype(np.int64)
    codes = np.unique((cells[:, 0] * n + cells[:, 1]) * n + cells[:, 2])
    return np.stack([codes // (n * n), codes // n % n, codes % n], 1) * step + step / 2


_LEVELS = 32
"""Scene colours are matched on a grid of this many levels a channel (each cell present once)."""
_CELLS = (np.stack(np.meshgrid(*[np.arange(_LEVELS)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) * (256.0 / _LEVELS)


def colour_cells(colours: np.ndarray) -> np.ndarray:
    """Each colour's (M, 3) uint8 cell of the `_LEVELS`-a-channel grid, as one int."""
    c = np.asarray(colours).astype(np.int32) * _LEVELS // 256
    return (c[:, 0] * _LEVELS + c[:, 1]) * _LEVELS + c[:, 2]


def _matches(colours: np.ndarray, palette: np.ndarray, config: RefineConfig) -> np.ndarray:
    """Which colours (M, 3) lie near one of the palette's (F, 3) in direction and brightness."""
    na = np.linalg.norm(colours, axis=1) + 1e-3
    nb = np.linalg.norm(palette, axis=1) + 1e-3
    cos = (colours / na[:, None]) @ (palette / nb[:, None]).T
    ratio = na[:, None] / nb[None]
    lo, hi = config.brightness
    return ((cos > np.cos(config.angle)) & (ratio > lo) & (ratio < hi)).any(1)


def _matched(points: np.ndarray, cells: np.ndarray, palette: np.ndarray, located: np.ndarray,
             config: RefineConfig) -> np.ndarray:
    """The points (M, 3) float64 within the search window around `located` whose colours match `palette`."""
    c0 = np.asarray(located, float)
    half = np.array([config.window, config.window, config.height])
    near = np.flatnonzero(np.abs(points[:, 0] - c0[0]) < half[0])
    sub = points[near]
    near = near[(np.abs(sub[:, 1] - c0[1]) < half[1]) & (np.abs(sub[:, 2] - c0[2]) < half[2])]
    present = np.zeros(len(_CELLS), bool)
    present[cells[near]] = True
    seen = np.flatnonzero(present)
    table = np.zeros(len(_CELLS), bool)
    table[seen] = _matches(_CELLS[seen], palette, config)
    return points[near[table[cells[near]]]].astype(np.float64)


def _part_labels(q: np.ndarray, voxel: float) -> tuple[np.ndarray, int]:
    """Each point's (P, 3) connected part (26-connected `voxel` cells; labels 1..count) and the count."""
    from scipy import ndimage
    voxels = np.floor((q - q.min(0)) / voxel).astype(np.int64)
    grid = np.zeros(voxels.max(0) + 1, bool)
    grid[tuple(voxels.T)] = True
    labels, count = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))
    return labels[tuple(voxels.T)], int(count)


def find_part(points: np.ndarray, cells: np.ndarray, palette: np.ndarray, located: np.ndarray,
              config: RefineConfig = RefineConfig()) -> np.ndarray | None:
    """The points (P, 3) of the connected part of `palette`'s colours (`config.voxel` cells) that holds
    the matched point nearest `located`, within the search window; None where there is no such part
    (too few matched points, none within `config.seed`): `points` of `scene_points`, `cells` their
    `colour_cells`, `palette` the object's `reference_colours`."""
    c0 = np.asarray(located, float)
    if len(palette) == 0 or not np.isfinite(c0).all():
        return None
    q = _matched(points, cells, palette, c0, config)
    if len(q) < config.min_points:
        return None
    dist = np.linalg.norm(q - c0, axis=1)
    nearest = int(np.argmin(dist))
    if dist[nearest] > config.seed:
        return None
    label, _ = _part_labels(q, config.voxel)
    part = q[label == label[nearest]]
    return part if len(part) >= config.min_points else None


def _sought_again(points: np.ndarray, cells: np.ndarray, palette: np.ndarray, located: np.ndarray,
                  config: RefineConfig):
    """(part, its accepted centre and extent, or None) found afresh around the matched point nearest `located`
    anywhere in its window (the module doc's `stand`): the search starts over from that point."""
    c0 = np.asarray(located, float)
    if len(palette) == 0 or not np.isfinite(c0).all():
        return None, None
    q = _matched(points, cells, palette, c0, config)
    if len(q) < config.min_points:
        return None, None
    at = c0.copy()
    at[:2] = q[int(np.argmin(np.linalg.norm(q - c0, axis=1))), :2]
    part = find_part(points, cells, palette, at, config)         # `at` keeps the grounder's vertical
    return part, _accept(part, at, config)


def _voxel_keys(points: np.ndarray, voxel: float) -> set:
    """The `voxel` cells (as tuples) that points (P, 3) fall in."""
    return set(map(tuple, np.floor(np.asarray(points) / voxel).astype(np.int64)))


def search_part(points: np.ndarray, cells: np.ndarray, palette: np.ndarray, located: np.ndarray,
                claimed: set, config: RefineConfig) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]] | None:
    """(part, (centre, extent)) of the connected part of `palette`'s colours nearest `located` within the
    `config.search` window, of at least `search_points` points, spanning at most `max_extent`, and not
    mostly in voxels of `claimed` (other objects' accepted parts); None where there is none."""
    from dataclasses import replace
    c0 = np.asarray(located, float)
    if len(palette) == 0 or not np.isfinite(c0).all():
        return None
    wide = replace(config, window=config.search)
    q = _matched(points, cells, palette, c0, wide)
    if len(q) < config.search_points:
        return None
    label, count = _part_labels(q, config.voxel)
    best, best_d = None, np.inf
    for k in range(1, count + 1):
        part = q[label == k]
        if len(part) < config.search_points or np.ptp(part[:, :2], axis=0).max() > config.max_extent:
            continue
        keys = _voxel_keys(part, config.voxel)
        if claimed and len(keys & claimed) * 2 > len(keys):
            continue
        lo, hi = part.min(0)[:2], part.max(0)[:2]
        d = float(np.linalg.norm((lo + hi) / 2 - c0[:2]))
        if d < best_d:
            best, best_d = part, d
    if best is None:
        return None
    lo, hi = best.min(0)[:2], best.max(0)[:2]
    out = c0.copy()
    out[:2] = (lo + hi) / 2
    return best, (out, np.stack([lo, hi]))


def _accept(part: np.ndarray | None, located: np.ndarray, config: RefineConfig) -> tuple[np.ndarray, np.ndarray] | None:
    """(refined centre (3,), horizontal extent (2, 2)) of a part, or None where the module doc's tests
    refuse it (it leaves the window, shifts the centre too far, or spans too much)."""
    if part is None:
        return None
    c0 = np.asarray(located, float)
    half = np.array([config.window, config.window])
    lo, hi = part.min(0)[:2], part.max(0)[:2]
    out = c0.copy()
    out[:2] = (lo + hi) / 2
    inside = (lo > c0[:2] - half + config.voxel).all() and (hi < c0[:2] + half - config.voxel).all()
    if not inside or np.linalg.norm(out[:2] - c0[:2]) > config.max_shift or (hi - lo).max() > config.max_extent:
        return None
    return out, np.stack([lo, hi])


def refine_centre(points: np.ndarray, cells: np.ndarray, palette: np.ndarray, located: np.ndarray,
                  config: RefineConfig = RefineConfig()) -> tuple[np.ndarray, np.ndarray] | None:
    """One object's refined centre (3,) (located's z) and its part's horizontal extent (2, 2) (lowest and
    highest x, y), or None where the module doc's tests refuse (`find_part`'s arguments)."""
    return _accept(find_part(points, cells, palette, located, config), located, config)


def part_shape(part: np.ndarray, located: np.ndarray, table: float, above_table: bool) -> np.ndarray:
    """`SHAPE_FIELDS` of a part's points (P, 3) found around `located` (3,), the table plane at `table`."""
    lo, hi = part.min(0), part.max(0)
    low, high = np.percentile(part[:, 2], (5, 95))
    shift = np.linalg.norm((lo[:2] + hi[:2]) / 2 - np.asarray(located, float)[:2])
    return np.array([lo[0], hi[0], lo[1], hi[1], lo[2] - table, hi[2] - table, low - table, high - table,
                     np.log(len(part)), float(above_table), shift])


def _shape_part(first, retried, accepted: bool, config: RefineConfig):
    """Which part an object's shape is measured on: the accepted one (the first try's, else the retry's
    above the table); where neither was accepted, the first unless it spans more than `max_extent` (the
    table or a merge), else the retry's; None where there is none."""
    if accepted:
        return retried if retried is not None else first
    if first is not None and np.ptp(first[:, :2], axis=0).max() <= config.max_extent:
        return first
    return retried


def table_height(points: np.ndarray, bin: float = 0.001) -> float:
    """The table plane's height (m): the most populated `bin` of the points' heights (the table fills
    most of every view), NaN without points."""
    z = np.asarray(points, float)[:, 2]
    if not len(z):
        return float("nan")
    counts = np.bincount(np.floor((z - z.min()) / bin).astype(np.int64))
    return float(z.min() + (np.argmax(counts) + 0.5) * bin)


def refine_parts(points: np.ndarray, colours: np.ndarray, references: np.ndarray, located: np.ndarray,
                 config: RefineConfig = RefineConfig(), types=None) -> Parts:
    """Every object's centre (n, 3) refined where it can be, the horizontal extent of the part it was
    refined to and every object's part shape (`Parts`): `points` and `colours` of `scene_points`,
    `references` (n, R, R, 3) uint8, `located` (n, 3) and `types` (n object types, or None: every object
    is refined) in one order. Objects of `config.skip_types` keep their located centre, but their part's
    shape is still measured."""
    located = np.asarray(located, float)
    if len(references) != len(located) or (types is not None and len(types) != len(located)):
        raise ValueError(f"refine_parts: {len(references)} reference images and "
                         f"{'no' if types is None else len(types)} types for {len(located)} located centres")
    out, extents = located.copy(), np.full((len(located), 2, 2), np.nan)
    shapes = np.full((len(located), len(SHAPE_FIELDS)), np.nan)
    moves = [True] * len(located) if types is None else [k not in config.skip_types for k in types]
    palettes = [reference_colours(ref, config) for ref in references]
    cells = colour_cells(colours)
    table = table_height(points)
    first = [find_part(points, cells, palettes[i], c0, config) for i, c0 in enumerate(located)]
    accepted = [_accept(part, c0, config) for part, c0 in zip(first, located)]
    retried = [None] * len(located)
    again = [i for i in range(len(located)) if accepted[i] is None]
    if again and config.table_cut > 0 and len(points):
        keep = points[:, 2] > table + config.table_cut
        above, above_cells = points[keep], cells[keep]
        for i in again:
            retried[i] = find_part(above, above_cells, palettes[i], located[i], config)
            accepted[i] = _accept(retried[i], located[i], config)
    parts = [_shape_part(first[i], retried[i], accepted[i] is not None, config) for i in range(len(located))]
    if config.stand > 0 and types is not None and len(points):
        high = points[:, 2] > table + config.stand
        for i in range(len(located)):
            if not moves[i]:
                continue
            rises = _rises(parts[i], table, config.stand)
            if stands(types[i]) and not rises:
                keep = high
            elif lies_flat(types[i]) and (accepted[i] is None or rises):
                keep = ~high & (points[:, 2] > table + FLAT_CUT)
            else:
                continue
            found, ok = _sought_again(points[keep], cells[keep], palettes[i], located[i], config)
            if ok is not None:
                accepted[i], retried[i], parts[i] = ok, found, found
    lost = [i for i in range(len(located)) if accepted[i] is None and moves[i]]
    if config.search > 0 and lost and len(points):
        claimed = set().union(*[_voxel_keys(parts[i], config.voxel) for i in range(len(located))
                                if accepted[i] is not None and parts[i] is not None])
        keep = points[:, 2] > table + config.table_cut
        above, above_cells = points[keep], cells[keep]
        for i in lost:
            found = search_part(above, above_cells, palettes[i], located[i], claimed, config)
            if found is not None:
                parts[i], accepted[i] = found
                retried[i] = found[0]
                claimed |= _voxel_keys(found[0], config.voxel)
    for i in range(len(located)):
        if accepted[i] is not None and moves[i]:
            out[i], extents[i] = accepted[i]
        if parts[i] is not None:
            shapes[i] = part_shape(parts[i], located[i], table, parts[i] is retried[i])
    return Parts(out, extents, shapes, table)


def _rises(part: np.ndarray | None, table: float, height: float) -> bool:
    """Whether a part's 95th-percentile height is at least `height` above the table plane."""
    return part is not None and np.percentile(part[:, 2], 95) - table >= height


def refine_centres(points: np.ndarray, colours: np.ndarray, references: np.ndarray, located: np.ndarray,
                   config: RefineConfig = RefineConfig(), types=None) -> tuple[np.ndarray, np.ndarray]:
    """`refine_parts`' centres (n, 3) and which were refined (n,) bool."""
    parts = refine_parts(points, colours, references, located, config, types)
    return parts.centres, ~np.isnan(parts.extents[:, 0, 0])


def observation_points(observation, cameras) -> tuple[np.ndarray, np.ndarray]:
    """`scene_points` of a live `sim.cameras.Observation`'s `cameras` at their own resolution, each camera's
    depth lifted with its own calibration."""
    cams = [observation.cameras[c] for c in cameras]
    return scene_points([c.rgb for c in cams], [c.depth for c in cams], [c.K for c in cams], [c.X_WC for c in cams])


def refine_observation(observation, cameras, references: np.ndarray, located: np.ndarray,
                       config: RefineConfig = RefineConfig(), types=None) -> Parts:
    """`refine_parts` of `located` (n, 3) from a live `sim.cameras.Observation`'s `cameras` at their own
    resolution; `references` (n, R, R, 3) and `types` (or None) in the same order."""
    points, colours = observation_points(observation, cameras)
    return refine_parts(points, colours, np.asarray(references, np.uint8), located, config, types)


def refine_cached(frames, located: np.ndarray, scored=None, config: RefineConfig = RefineConfig(),
                  progress: bool = False) -> Parts:
    """`refine_parts` observation by observation from frame cache `frames` (`grounding.data`, the same
    episodes as the `scored` cache, at the cameras' own resolution; ValueError where they differ):
    `located` ((len(frames), N, 3), `grounding.evaluate.score`'s, NaN where unscored) -> `Parts` with a
    leading observation axis (centres (len(frames), N, 3), extents (..., N, 2, 2), shapes (..., N,
    len(SHAPE_FIELDS)), table (len(frames),); NaN where not refined or unscored)."""
    from tqdm import tqdm
    out = np.array(located, np.float64)
    extents = np.full(out.shape[:2] + (2, 2), np.nan)
    shapes = np.full(out.shape[:2] + (len(SHAPE_FIELDS),), np.nan)
    table = np.full(len(out), np.nan)
    same = scored is None or [(e["path"], e["steps"]) for e in scored.episodes] == \
        [(e["path"], e["steps"]) for e in frames.episodes]
    if len(out) != len(frames) or not same:
        raise ValueError(f"refine: the frame cache {getattr(frames, 'path', '')} holds other episodes than the "
                         f"scored cache {getattr(scored, 'path', '')} ({len(frames)} against {len(out)} observations)")
    rgb, depth, K, X = (frames.array(k) for k in ("rgb", "depth", "K", "X_WC"))
    refs = frames.array("references")
    for m in tqdm(range(len(out)), desc="refine", disable=not progress, mininterval=5):
        episode = frames.episodes[frames.episode_of(m)]
        n = len(episode["objects"])
        if not np.isfinite(out[m, :n]).all():
            continue
        points, colours = scene_points(rgb[m], depth[m] / 1000.0, K[m], X[m])
        out[m, :n], extents[m, :n], shapes[m, :n], table[m] = refine_parts(
            points, colours, refs[frames.episode_of(m), :n], out[m, :n], config, episode.get("types"))
    return Parts(out, extents, shapes, table)
