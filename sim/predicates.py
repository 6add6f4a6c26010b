"""The symbolic state of the tabletop world: which ground atoms of `planner/domains/tabletop.pddl` hold.

`true_atoms(snapshot)` returns every true ground atom over the snapshot's objects (arity 0: free;
arity 1 over every object; arity 2 over ordered pairs of distinct objects) as the planner's own
`Atom`s. `all_ground_atoms(objects)` lists every candidate atom, sorted, and `state_vector` gives
the truth of each candidate: what the grounding model learns to predict.

Geometry (frames as in `sim.snapshot`: z up, robot base at the origin, +x towards the front
camera, +y the robot's left). Each object is its oriented bounding box. Its *bottom* and *top* are
the lowest and highest z of the box; its *footprint* is the box's shadow on the xy plane, and a
footprint *grown by m* is the shadow of the box with every half extent increased by m. "x over
F" means x's centre, projected straight down, lies in footprint F. Tolerances are the fields of
`PredicateConfig` (defaults in brackets, metres).

| predicate        | true when                                                                          |
|------------------|------------------------------------------------------------------------------------|
| free             | the gripper holds nothing                                                          |
| holding(x)       | x is in `snapshot.held` (a handled fixture: its handle is grasped)                 |
| in(x, y)         | y is a container, x is not held, x is over y's footprint grown by `in_margin`      |
|                  | [0.01], and bottom(y) - `in_margin` <= bottom(x) < top(y) - `on_height_tol`        |
|                  | (x reaches into y below its rim; no contact needed)                                |
| on(x, y)         | x is not held, x and y touch, abs(bottom(x) - top(y)) <= `on_height_tol` [0.01],   |
|                  | x's centre is higher than y's, x is over y's footprint grown by `on_margin`        |
|                  | [0.01]. Excludes in(x, y) by the height test                                       |
| above(x, y)      | bottom(x) >= top(y) - `above_height_tol` [0.01], x's centre is higher than y's,    |
|                  | and x is over y's footprint or y is over x's footprint, both grown by              |
|                  | `above_margin` [0.01]. Held objects too; transitive along a stack; on => above     |
| clear(x)         | x is not held and no object is on x (objects *in* a container leave it clear)      |
| ground(x)        | x is not held, touches the table or abs(bottom(x) - table_height) <=               |
|                  | `ground_tol` [0.01], and is neither on nor in any object                           |
| empty(x)         | x is a container with no particles and no object in it                             |
| open(x)          | x has a joint (drawer, tap, button) at >= `open_threshold` [0.5] of its travel,    |
|                  | or x is a jar with no lid on or in it; false for everything else                   |
| left(x, y)       | seen by a viewer standing in `viewer_direction` [+x: where the front camera is],   |
|                  | facing the table: x's centre is more than `direction_margin` [0.03] further to     |
|                  | the viewer's left than y's (default: y(x) < y(y) - 0.03, i.e. the robot's right)   |
| right(x, y)      | left(y, x)                                                                         |
| front(x, y)      | x's centre is more than `direction_margin` nearer the viewer than y's              |
|                  | (default: x(x) > x(y) + 0.03, i.e. further from the robot)                         |
| behind(x, y)     | front(y, x)                                                                        |

left/right/front/behind compare centres along one axis only (as CLEVR does): a pair may be both
left and front, and a pair within the dead band of an axis is neither (the thesis found nearly
aligned pairs ambiguous). They hold for held and stacked objects too, except between two objects
that are vertically related (one above or inside the other), where they are all false.
Converses (right, behind) are transposes, so left(a, b) iff right(b, a) holds by construction.

What the world must provide: an object's box ends at its supporting surface where things rest on
it (a grill's box tops out at its grate, a jar's at its rim, so a lid resting on the rim is on
the jar), `contacts` for touching pairs, `held` for grasped objects, `joint` for drawers, taps
and buttons, `particles` for containers.
"""
from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass, fields
from functools import lru_cache
from typing import Callable, Iterable, Mapping

import numpy as np

from planner.symbols import Atom

from .snapshot import WorldSnapshot

ARTICULATED_KINDS = frozenset({"drawer", "tap", "button"})  # kinds whose `joint` is required
RESERVED_NAMES = frozenset({"table", "gripper"})             # contact partners that are not objects
_NAME = re.compile(r"[a-z][a-z0-9_-]*\Z")


def _real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class PredicateConfig:
    """Tolerances of the predicate definitions (metres unless stated); see the module table."""

    on_height_tol: float = 0.01      # |bottom(x) - top(y)| allowed for on(x, y)
    on_margin: float = 0.01          # growth of y's footprint that x's centre must lie in, on(x, y)
    above_height_tol: float = 0.01   # x's bottom may be this far below y's top, above(x, y)
    above_margin: float = 0.01       # growth of the footprints, above(x, y)
    in_margin: float = 0.01          # growth of the container's footprint and depth, in(x, y)
    ground_tol: float = 0.01         # |bottom(x) - table_height| for ground(x) without a contact
    open_threshold: float = 0.5      # fraction of the joint's travel from which open(x) holds
    direction_margin: float = 0.03   # dead band of left/right/front/behind
    viewer_direction: tuple[float, float] = (1.0, 0.0)  # xy direction from the table to the viewer
    pose_tol: float = 1e-6           # allowed |R^T R - I| and |det R - 1| of a pose's rotation

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "viewer_direction":
                v = np.asarray(value, dtype=float)
                if v.shape != (2,) or not np.all(np.isfinite(v)) or np.hypot(*v) < 1e-9:
                    raise ValueError(f"PredicateConfig.viewer_direction must be a non-zero (x, y) "
                                     f"pair, got {value!r}")
                object.__setattr__(self, f.name, tuple(float(c) for c in v / np.hypot(*v)))
            elif not (_real(value) and value >= 0):
                raise ValueError(f"PredicateConfig.{f.name} must be a finite number >= 0, got {value!r}")
        if not 0 < self.open_threshold < 1:
            raise ValueError(f"PredicateConfig.open_threshold must lie in (0, 1), got {self.open_threshold}")
        # on(x, y) must imply above(x, y):
        if self.above_height_tol < self.on_height_tol:
            raise ValueError("PredicateConfig.above_height_tol must be >= on_height_tol (on implies above)")
        if self.above_margin < self.on_margin:
            raise ValueError("PredicateConfig.above_margin must be >= on_margin (on implies above)")


# ----------------------------------------------------------------------------------------------
# The domain's vocabulary (read once from the PDDL file, the one place it is written)


@lru_cache(maxsize=1)
def domain_vocabulary() -> tuple[dict[str, int], frozenset[str]]:
    """(predicate -> arity, concrete object types) of the tabletop domain (`planner.vocabulary`)."""
    from planner.vocabulary import concrete_types, vocabulary
    return vocabulary()[1], concrete_types()


def _check_name_kind(name: object, kind: object) -> None:
    if not isinstance(name, str) or not _NAME.match(name) or name in RESERVED_NAMES:
        raise ValueError(f"object {name!r}: a name must be a lowercase PDDL name "
                         f"([a-z][a-z0-9_-]*) other than {sorted(RESERVED_NAMES)}")
    kinds = domain_vocabulary()[1]
    if kind not in kinds:
        raise ValueError(f"object '{name}': unknown kind {kind!r} (kinds of the tabletop domain: "
                         f"{', '.join(sorted(kinds))})")


# ----------------------------------------------------------------------------------------------
# Geometry of a snapshot as arrays (objects in name order)


@dataclass(frozen=True)
class SceneGeometry:
    """Per-object arrays of a validated snapshot, index i = the i-th name in sorted order."""

    names: tuple[str, ...]
    kinds: tuple[str, ...]
    centre: np.ndarray      # (N, 3)
    rotation: np.ndarray    # (N, 3, 3) world-from-object
    half: np.ndarray        # (N, 3) half extents
    bottom: np.ndarray      # (N,) lowest z of the box
    top: np.ndarray         # (N,) highest z of the box
    held: np.ndarray        # (N,) bool
    container: np.ndarray   # (N,) bool
    joint: np.ndarray       # (N,) float, NaN where the object has no joint
    particles: np.ndarray   # (N,) int
    contact: np.ndarray     # (N, N) bool, symmetric, object-object contact
    on_table: np.ndarray    # (N,) bool, contact with "table"
    table_height: float

    def over(self, margin: float) -> np.ndarray:
        """(N, N) bool: [i, j] = i's centre, projected along z, lies in j's footprint grown by margin.

        Exact for any orientation: the vertical line through i's centre meets j's grown box iff
        the intervals of height it spends inside each of the box's three slabs intersect.
        """
        R, H = self.rotation, self.half + margin                     # (N,3,3), (N,3)
        d = self.centre[:, None, :2] - self.centre[None, :, :2]      # (N,N,2) centre_i - centre_j
        a = np.einsum("jlk,ijl->ijk", R[:, :2, :], d)                # local coords of the line at dz=0
        b = np.broadcast_to(R[:, 2, :], a.shape)                     # local direction of world z
        flat = np.abs(b) < 1e-9
        safe = np.where(flat, 1.0, b)
        t1, t2 = (-H - a) / safe, (H - a) / safe
        lo = np.where(flat, -np.inf, np.minimum(t1, t2)).max(axis=-1)
        hi = np.where(flat, np.inf, np.maximum(t1, t2)).min(axis=-1)
        inside_flat = np.where(flat, np.abs(a) <= H, True).all(axis=-1)
        return inside_flat & (lo <= hi)


def _array(value: object, shape: tuple[int, ...]) -> np.ndarray | None:
    """value as a finite float array of the given shape, or None."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
    return arr if arr.shape == shape and np.all(np.isfinite(arr)) else None


def _validate(snapshot: WorldSnapshot, pose_tol: float) -> None:
    if not isinstance(snapshot, WorldSnapshot):
        raise TypeError(f"expected a WorldSnapshot, got {type(snapshot).__name__}")
    if not _real(snapshot.table_height):
        raise ValueError(f"snapshot.table_height must be a finite number, got {snapshot.table_height!r}")
    for key, o in snapshot.objects.items():
        _check_name_kind(getattr(o, "name", None), getattr(o, "kind", None))
        if key != o.name:
            raise ValueError(f"object '{o.name}' is stored under the key {key!r}")
        pose = _array(o.pose, (4, 4))
        if pose is None:
            raise ValueError(f"object '{o.name}': pose must be a finite 4x4 transform, got {o.pose!r}")
        R = pose[:3, :3]
        if (np.abs(pose[3] - (0, 0, 0, 1)).max() > pose_tol or np.abs(R.T @ R - np.eye(3)).max() > pose_tol
                or abs(np.linalg.det(R) - 1) > pose_tol):
            raise ValueError(f"object '{o.name}': pose must be a rigid transform (orthonormal rotation, "
                             f"det 1, last row 0 0 0 1), got\n{pose}")
        half = _array(o.half_extents, (3,))
        if half is None or np.any(half <= 0):
            raise ValueError(f"object '{o.name}': half_extents must be 3 positive numbers, "
                             f"got {o.half_extents!r}")
        if o.kind in ARTICULATED_KINDS:
            if not (_real(o.joint) and 0 <= o.joint <= 1):
                raise ValueError(f"object '{o.name}': a {o.kind} needs a joint value in [0, 1], "
                                 f"got {o.joint!r}")
        elif o.joint is not None:
            raise ValueError(f"object '{o.name}': a {o.kind} has no joint (only "
                             f"{', '.join(sorted(ARTICULATED_KINDS))} do), got joint={o.joint!r}")
        if not isinstance(o.particles, numbers.Integral) or isinstance(o.particles, bool) or o.particles < 0:
            raise ValueError(f"object '{o.name}': particles must be an integer >= 0, got {o.particles!r}")
        if o.particles and not o.container:
            raise ValueError(f"object '{o.name}': holds {o.particles} particles but is not a container")
    for name in snapshot.held:
        if name not in snapshot.objects:
            raise ValueError(f"held object {name!r} is not an object of the snapshot")
    known = set(snapshot.objects) | RESERVED_NAMES
    for pair in snapshot.contacts:
        if len(pair) != 2 or not set(pair) <= known:
            raise ValueError(f"contact {sorted(pair)} must name two of the snapshot's objects, "
                             f"'table' or 'gripper'")


def scene_geometry(snapshot: WorldSnapshot, config: PredicateConfig = PredicateConfig()) -> SceneGeometry:
    """Validate the snapshot (errors name the object) and turn it into arrays."""
    _validate(snapshot, config.pose_tol)
    names = tuple(sorted(snapshot.objects))
    objs = [snapshot.objects[n] for n in names]
    n = len(names)
    poses = np.array([np.asarray(o.pose, dtype=float) for o in objs]).reshape(n, 4, 4)
    half = np.array([np.asarray(o.half_extents, dtype=float) for o in objs]).reshape(n, 3)
    rotation, centre = poses[:, :3, :3], poses[:, :3, 3]
    half_z = np.einsum("nk,nk->n", np.abs(rotation[:, 2, :]), half)  # half height of the world AABB
    index = {name: i for i, name in enumerate(names)}
    contact = np.zeros((n, n), dtype=bool)
    on_table = np.zeros(n, dtype=bool)
    for pair in snapshot.contacts:
        a, b = sorted(pair)
        if a in index and b in index:
            contact[index[a], index[b]] = contact[index[b], index[a]] = True
        elif "table" in pair and (other := b if a == "table" else a) in index:
            on_table[index[other]] = True
    return SceneGeometry(
        names=names, kinds=tuple(o.kind for o in objs), centre=centre, rotation=rotation, half=half,
        bottom=centre[:, 2] - half_z, top=centre[:, 2] + half_z,
        held=np.array([nm in snapshot.held for nm in names], dtype=bool),
        container=np.array([bool(o.container) for o in objs], dtype=bool),
        joint=np.array([np.nan if o.joint is None else float(o.joint) for o in objs], dtype=float),
        particles=np.array([int(o.particles) for o in objs], dtype=int),
        contact=contact, on_table=on_table, table_height=float(snapshot.table_height))


# ----------------------------------------------------------------------------------------------
# One rule per predicate, evaluated in this order; `t` holds the predicates computed so far.
# Unary rules return (N,) bool, binary rules (N, N) bool with [i, j] = pred(names[i], names[j]).

Truth = dict[str, np.ndarray]


def _pairs(g: SceneGeometry) -> np.ndarray:
    return ~np.eye(len(g.names), dtype=bool)


def rule_holding(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """holding(x): x is one of `snapshot.held` (the gripper's fingers both touch it)."""
    return g.held.copy()


def rule_free(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """free: the gripper holds nothing (`snapshot.held` is empty)."""
    return np.array(not t["holding"].any())


def rule_in(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """in(x, y): x sits inside the container y. y is a container, x is not held, x's centre lies
    over y's footprint grown by `in_margin`, and x's bottom lies between y's bottom - `in_margin`
    and y's top (the rim) - `on_height_tol`: lower than an object resting on the rim would be,
    so in and on exclude each other. No contact is needed (a bottle may stand in a cup)."""
    inside = ((g.bottom[:, None] >= g.bottom[None, :] - c.in_margin)
              & (g.bottom[:, None] < g.top[None, :] - c.on_height_tol))
    return _pairs(g) & g.container[None, :] & ~t["holding"][:, None] & inside & g.over(c.in_margin)


def rule_on(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """on(x, y): x rests on y. x is not held, x and y are in contact,
    |bottom(x) - top(y)| <= `on_height_tol`, x's centre is higher than y's, and x's centre lies
    over y's footprint grown by `on_margin` (y supports its weight)."""
    level = np.abs(g.bottom[:, None] - g.top[None, :]) <= c.on_height_tol
    higher = g.centre[:, 2][:, None] > g.centre[:, 2][None, :]
    return _pairs(g) & ~t["holding"][:, None] & g.contact & level & higher & g.over(c.on_margin)


def rule_above(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """above(x, y): bottom(x) >= top(y) - `above_height_tol`, x's centre is higher than y's,
    and x's centre lies over y's footprint or y's centre over x's, both grown by `above_margin`.
    Pure geometry: held objects count, every level of a stack is above every lower level, and
    on(x, y) implies above(x, y) (the config keeps above's tolerances at least on's)."""
    clear_of_top = g.bottom[:, None] >= g.top[None, :] - c.above_height_tol
    higher = g.centre[:, 2][:, None] > g.centre[:, 2][None, :]
    over = g.over(c.above_margin)
    return _pairs(g) & clear_of_top & higher & (over | over.T)


def rule_clear(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """clear(x): x is not held and no object is on x. Objects in a container do not make it
    unclear (put-in needs no clear container), held objects above x do not either."""
    return ~t["holding"] & ~t["on"].any(axis=0)


def rule_ground(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """ground(x): x rests directly on the table: x is not held, touches "table" or has
    |bottom(x) - table_height| <= `ground_tol`, and is neither on nor in any object."""
    low = (np.abs(g.bottom - g.table_height) <= c.ground_tol) | g.on_table
    return low & ~t["holding"] & ~t["on"].any(axis=1) & ~t["in"].any(axis=1)


def rule_empty(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """empty(x): x is a container with 0 particles and no object in it; false otherwise."""
    return g.container & (g.particles == 0) & ~t["in"].any(axis=0)


def rule_open(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """open(x): x has a joint (drawer pulled out, tap turned on, button pressed) at
    >= `open_threshold` of its travel; or x is a jar and no object of kind lid is on or in it.
    False for every other object."""
    kinds = np.array(g.kinds)
    lid_on = ((t["on"] | t["in"]) & (kinds == "lid")[:, None]).any(axis=0)
    jointed = ~np.isnan(g.joint)
    by_joint = jointed & (np.nan_to_num(g.joint, nan=0.0) >= c.open_threshold)
    return by_joint | ((kinds == "jar") & ~lid_on)


def _viewer_axes(c: PredicateConfig) -> tuple[np.ndarray, np.ndarray]:
    """(towards the viewer, the viewer's left) as xy unit vectors; left = z x (viewing direction)."""
    v = np.array(c.viewer_direction)    # a unit vector (PredicateConfig normalises it)
    return v, np.array([v[1], -v[0]])


def direction_excess(centres: np.ndarray, c: PredicateConfig = PredicateConfig()) -> dict[str, np.ndarray]:
    """How far (m) each centre i (N, 2 or 3) lies beyond centre j along the viewer's axes, past the
    dead band: {"left": [i, j], "front": [i, j]}; left(i, j) / front(i, j) hold where it is > 0 and
    the two are not vertically related. The one definition of the horizontal relations."""
    toward, left = _viewer_axes(c)
    xy = np.asarray(centres, float)[:, :2]
    out = {}
    for name, axis in (("left", left), ("front", toward)):
        s = xy @ axis
        out[name] = s[:, None] - s[None, :] - c.direction_margin
    return out


def _horizontal(g: SceneGeometry, t: Truth, c: PredicateConfig, name: str) -> np.ndarray:
    """[i, j]: i's centre exceeds j's along the viewer's `name` axis by more than the dead band, and
    the two are not vertically related (neither above nor inside the other)."""
    vertical = t["above"] | t["above"].T | t["in"] | t["in"].T
    return (direction_excess(g.centre, c)[name] > 0) & ~vertical


def rule_left(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """left(x, y): for the viewer at `viewer_direction` (default +x, the front camera, facing the
    robot), x's centre is more than `direction_margin` further to the viewer's left than y's
    (default: y_x < y_y - margin, the robot's right), and x, y are not vertically related."""
    return _horizontal(g, t, c, "left")


def rule_right(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """right(x, y): left(y, x)."""
    return t["left"].T.copy()


def rule_front(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """front(x, y): x's centre is more than `direction_margin` nearer the viewer than y's
    (default: x_x > x_y + margin, further from the robot), and x, y are not vertically related."""
    return _horizontal(g, t, c, "front")


def rule_behind(g: SceneGeometry, t: Truth, c: PredicateConfig) -> np.ndarray:
    """behind(x, y): front(y, x)."""
    return t["front"].T.copy()


RULES: dict[str, Callable[[SceneGeometry, Truth, PredicateConfig], np.ndarray]] = {
    "holding": rule_holding, "free": rule_free, "in": rule_in, "on": rule_on, "above": rule_above,
    "clear": rule_clear, "ground": rule_ground, "empty": rule_empty, "open": rule_open,
    "left": rule_left, "right": rule_right, "front": rule_front, "behind": rule_behind,
}


# ----------------------------------------------------------------------------------------------
# The public API


def truth_arrays(snapshot: WorldSnapshot, config: PredicateConfig = PredicateConfig()
                 ) -> tuple[tuple[str, ...], Truth]:
    """(object names in sorted order, predicate -> bool array indexed by those names)."""
    g = scene_geometry(snapshot, config)
    t: Truth = {}
    for name, rule in RULES.items():
        t[name] = rule(g, t, config)
    return g.names, t


def true_atoms(snapshot: WorldSnapshot, config: PredicateConfig = PredicateConfig()) -> frozenset[Atom]:
    """Every true ground atom of the tabletop domain over the snapshot's objects."""
    names, t = truth_arrays(snapshot, config)
    out: list[Atom] = []
    for pred, value in t.items():
        if value.ndim == 0:
            if value:
                out.append(Atom(pred))
        elif value.ndim == 1:
            out.extend(Atom(pred, names[i]) for i in np.flatnonzero(value))
        else:
            out.extend(Atom(pred, names[i], names[j]) for i, j in zip(*np.nonzero(value)))
    return frozenset(out)


def all_ground_atoms(names_with_kinds: Mapping[str, str] | Iterable[tuple[str, str]]) -> list[Atom]:
    """Every candidate ground atom over the objects, sorted: free, each unary predicate of each
    object, each binary predicate of each ordered pair of distinct objects. The same objects give
    the same list whatever their order; names and kinds are checked against the domain."""
    items = names_with_kinds.items() if isinstance(names_with_kinds, Mapping) else names_with_kinds
    pairs = tuple(sorted((name, kind) for name, kind in items))
    for name, kind in pairs:
        _check_name_kind(name, kind)
    names = [name for name, _ in pairs]
    if len(set(names)) != len(names):
        dup = sorted({x for x in names if names.count(x) > 1})
        raise ValueError(f"object {dup[0]!r} is listed more than once")
    return list(_ground_atoms(tuple(names)))


@lru_cache(maxsize=256)
def _ground_atoms(names: tuple[str, ...]) -> tuple[Atom, ...]:
    atoms = []
    for pred, arity in domain_vocabulary()[0].items():
        if arity == 0:
            atoms.append(Atom(pred))
        elif arity == 1:
            atoms.extend(Atom(pred, x) for x in names)
        elif arity == 2:
            atoms.extend(Atom(pred, x, y) for x in names for y in names if x != y)
        else:  # pragma: no cover - the tabletop domain has none
            raise ValueError(f"predicate '{pred}' has arity {arity}; only 0-2 are grounded")
    return tuple(sorted(atoms))


def objects_of(snapshot: WorldSnapshot) -> dict[str, str]:
    """name -> kind of every object of the snapshot (what `all_ground_atoms` takes)."""
    return {name: o.kind for name, o in snapshot.objects.items()}


def state_vector(snapshot: WorldSnapshot, config: PredicateConfig = PredicateConfig(),
                 candidates: list[Atom] | None = None) -> np.ndarray:
    """Truth (bool array) of each candidate atom, by default `all_ground_atoms(objects_of(snapshot))`."""
    if candidates is None:
        candidates = all_ground_atoms(objects_of(snapshot))
    true = true_atoms(snapshot, config)
    return np.fromiter((a in true for a in candidates), dtype=bool, count=len(candidates))
