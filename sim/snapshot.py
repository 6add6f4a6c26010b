"""A simulator-independent snapshot of the world: what the symbolic state is computed from.

`sim.world` fills a `WorldSnapshot` from the Drake plant's state; `sim.predicates` turns it
into the true ground atoms of the tabletop domain. Keeping the two apart lets predicates be
tested on hand-built snapshots where the truth is known, with no physics in the loop.

Frames: world frame z up, table top at ``table_height``; the robot base sits at the world
origin, +x points away from the robot (towards the front camera), +y to the robot's left.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ObjectState:
    """One named object of the scene, reduced to what predicates need.

    name:          PDDL object name ("block1", "cup2", ...).
    kind:          PDDL type in planner/domains/tabletop.pddl ("block", "cup", "tap", ...).
    pose:          4x4 world-from-object transform X_WO; the object frame's origin is the centre
                   of the object's bounding box.
    half_extents:  (3,) half sizes of the object's bounding box along the object frame's axes.
    joint:         articulation value normalised to [0, 1] (0 = closed / off / released, 1 = fully
                   open / on / pressed), None for objects without a joint.
    particles:     number of particles (or small items) currently inside this container.
    container:     whether things can be inside this object (cup, bowl, dustpan, rack, drawer, jar).
    """

    name: str
    kind: str
    pose: np.ndarray
    half_extents: np.ndarray
    joint: float | None = None
    particles: int = 0
    container: bool = False

    @property
    def position(self) -> np.ndarray:
        return self.pose[:3, 3]


@dataclass(frozen=True)
class WorldSnapshot:
    """The whole scene at one instant.

    contacts: unordered pairs of names in contact; names are object names, "table" or "gripper".
    held:     names of objects held by the gripper (both fingers touch the object).
    """

    objects: dict[str, ObjectState]
    contacts: frozenset[frozenset[str]] = field(default_factory=frozenset)
    held: frozenset[str] = field(default_factory=frozenset)
    table_height: float = 0.0

    def in_contact(self, a: str, b: str) -> bool:
        return frozenset((a, b)) in self.contacts


def free_spot(snapshot: WorldSnapshot, radius: float, rng: np.random.Generator, *,
              x: tuple[float, float] = (0.35, 0.65), y: tuple[float, float] = (-0.28, 0.28),
              reach: tuple[float, float] = (0.35, 0.66), clearance: float = 0.03,
              exclude: tuple[str, ...] = (), keep_out=(), tries: int = 200) -> np.ndarray | None:
    """A random (x, y) on the table, in the arm's top-down reach (`reach`: horizontal distance
    from the base), where a footprint of `radius` keeps `clearance` from every object's footprint
    circle (objects in `exclude` ignored) and from the circles `keep_out` ((x, y), r) (room that
    something will sweep, such as an opening drawer); None when `tries` draws find none."""
    others = [o for n, o in snapshot.objects.items() if n not in exclude]
    keep_out = [(np.asarray(c, float), float(r)) for c, r in keep_out]
    for _ in range(tries):
        p = np.array([rng.uniform(*x), rng.uniform(*y)])
        if not reach[0] <= np.hypot(*p) <= reach[1]:
            continue
        if all(np.linalg.norm(p - o.position[:2]) > radius + np.linalg.norm(o.half_extents[:2]) + clearance
               for o in others) and all(np.linalg.norm(p - c) > radius + r + clearance for c, r in keep_out):
            return p
    return None
