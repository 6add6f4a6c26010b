"""The object library: every tabletop object built in code from primitive shapes.

Each kind has a PDDL type of `planner/domains/tabletop.pddl`, collision and visual geometry, a
mass, friction and consistent contact properties (movable objects compliant hydroelastic, fixtures
and the table rigid hydroelastic, everything with point-contact fallback parameters), a default
colour and an optional articulation (button: prismatic cap, tap: revolute lever, drawer: prismatic
drawer) or container interior (cup, bowl, jar, rack, dustpan, drawer).

Frames: an object's *base frame* has its origin at the centre of the object's bottom face, z up;
fixtures face the robot along their local -x (the drawer opens towards -x). A scene places the base
frame; movable objects are free bodies, fixtures are welded to the table.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from pydrake.geometry import (
    AddCompliantHydroelasticProperties,
    AddContactMaterial,
    AddRigidHydroelasticProperties,
    Box,
    Cylinder,
    Ellipsoid,
    GeometryInstance,
    MakePhongIllustrationProperties,
    PerceptionProperties,
    ProximityProperties,
    RenderLabel,
    Rgba,
    Shape,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import (
    CalcSpatialInertia,
    ModelInstanceIndex,
    PrismaticJoint,
    RevoluteJoint,
    SpatialInertia,
)

RGBA = tuple[float, float, float, float]

PALETTE: dict[str, RGBA] = {
    "red": (0.85, 0.12, 0.12, 1.0),
    "green": (0.15, 0.70, 0.20, 1.0),
    "blue": (0.15, 0.30, 0.85, 1.0),
    "yellow": (0.95, 0.85, 0.10, 1.0),
    "orange": (0.95, 0.50, 0.10, 1.0),
    "purple": (0.55, 0.20, 0.75, 1.0),
    "cyan": (0.10, 0.80, 0.85, 1.0),
    "magenta": (0.90, 0.20, 0.65, 1.0),
    "white": (0.95, 0.95, 0.95, 1.0),
    "black": (0.08, 0.08, 0.08, 1.0),
    "gray": (0.50, 0.50, 0.52, 1.0),
    "brown": (0.50, 0.30, 0.12, 1.0),
    "pink": (0.98, 0.60, 0.70, 1.0),
    "olive": (0.50, 0.55, 0.12, 1.0),
    "navy": (0.08, 0.12, 0.45, 1.0),
    "teal": (0.05, 0.50, 0.50, 1.0),
    # held out: random scenes use them only when asked (`sim.scene.HELDOUT_COLORS`), so that an
    # evaluation split can show colours no training scene had
    "lime": (0.60, 0.92, 0.15, 1.0),
    "salmon": (0.98, 0.55, 0.45, 1.0),
    "lavender": (0.72, 0.62, 0.95, 1.0),
    "gold": (0.85, 0.68, 0.20, 1.0),
    "maroon": (0.45, 0.05, 0.18, 1.0),
    "sky": (0.50, 0.78, 0.98, 1.0),
    "mint": (0.62, 0.95, 0.78, 1.0),
    "plum": (0.40, 0.15, 0.40, 1.0),
}
"""Named colours a scene may use (or any RGB(A) list in [0, 1])."""

# Colours of parts that do not take the object's colour.
_METAL = (0.62, 0.63, 0.66, 1.0)
_DARK = (0.18, 0.18, 0.20, 1.0)
_WOOD = (0.70, 0.52, 0.32, 1.0)
TABLE_COLOR: RGBA = (0.72, 0.62, 0.48, 1.0)
PARTICLE_COLOR: RGBA = (0.95, 0.95, 0.30, 1.0)
PARTICLE_RADIUS = 0.007
PARTICLE_MASS = 0.003
PARTICLE_FRICTION = 0.3


# ---------------------------------------------------------------------------------------------
# Model description (pure data, no plant)

@dataclass(frozen=True)
class Part:
    """One primitive shape rigidly attached to a link, pose X_LP in the link frame."""

    shape: Shape
    X_LP: RigidTransform
    color: RGBA | None = None  # None: the object's colour
    collide: bool = True
    visual: bool = True


@dataclass(frozen=True)
class Link:
    name: str
    parts: tuple[Part, ...]
    mass: float


@dataclass(frozen=True)
class Articulation:
    """A one-dof joint from the base link to `child`; q = `closed` is normalised 0, `open` is 1."""

    type: str  # "prismatic" | "revolute"
    child: str
    X_BJ: RigidTransform  # joint frame on the base; the child frame coincides with it at q = 0
    axis: tuple[float, float, float]
    lower: float
    upper: float
    closed: float
    open: float
    damping: float

    def normalise(self, q: float) -> float:
        return float(np.clip((q - self.closed) / (self.open - self.closed), 0.0, 1.0)) + 0.0  # no -0.0

    def denormalise(self, value: float) -> float:
        return self.closed + float(value) * (self.open - self.closed)


@dataclass(frozen=True)
class Interior:
    """A container's inside: an axis-aligned box in the frame of link `link`."""

    link: str
    center: tuple[float, float, float]
    half: tuple[float, float, float]

    def contains(self, p_L: np.ndarray) -> bool:
        return bool(np.all(np.abs(np.asarray(p_L) - self.center) <= self.half))


@dataclass(frozen=True)
class ObjectModel:
    """Everything needed to add one object to a plant. links[0] is the base link."""

    links: tuple[Link, ...]
    articulation: Articulation | None = None
    interior: Interior | None = None
    gravity: bool = True  # False for the button: its cap stays where it is pushed

    def link_corners(self) -> dict[str, np.ndarray]:
        """(8*k, 3) corners of each link's part boxes, in that link's frame."""
        out = {}
        for link in self.links:
            pts = []
            for part in link.parts:
                h = _half_extents(part.shape)
                signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
                pts.append((part.X_LP.rotation().matrix() @ (signs * h).T).T + part.X_LP.translation())
            out[link.name] = np.concatenate(pts)
        return out


@dataclass(frozen=True)
class Kind:
    """A library entry. `size` is a kind-specific tuple of metres documented in `size_doc`."""

    name: str
    pddl_type: str
    movable: bool
    default_size: tuple[float, ...]
    size_doc: str
    default_color: str
    build: Callable[[tuple[float, ...]], ObjectModel]
    max_particles: int = 0  # > 0: the kind starts with particles inside (cups)
    footprint_margin: float = 0.01
    colorful: bool = True  # random scenes recolour it (False: keeps its natural colour)

    @property
    def articulated(self) -> bool:
        return self.build(self.default_size).articulation is not None

    @property
    def container(self) -> bool:
        return self.build(self.default_size).interior is not None


def _half_extents(shape: Shape) -> np.ndarray:
    if isinstance(shape, Box):
        return np.array([shape.width(), shape.depth(), shape.height()]) / 2
    if isinstance(shape, Cylinder):
        return np.array([shape.radius(), shape.radius(), shape.length() / 2])
    if isinstance(shape, Sphere):
        return np.full(3, shape.radius())
    if isinstance(shape, Ellipsoid):
        return np.array([shape.a(), shape.b(), shape.c()])
    raise TypeError(f"unsupported shape {type(shape).__name__}")


def _box(size, xyz, color=None, rpy=(0, 0, 0), **kw) -> Part:
    return Part(Box(*size), RigidTransform(RollPitchYaw(rpy), xyz), color, **kw)


def _cyl(radius, length, xyz, color=None, rpy=(0, 0, 0), **kw) -> Part:
    return Part(Cylinder(radius, length), RigidTransform(RollPitchYaw(rpy), xyz), color, **kw)


def _ring(radius: float, height: float, thickness: float, z0: float, n: int, color=None) -> list[Part]:
    """n wall boxes around a circle of outer `radius`, from height z0 to z0 + height."""
    length = 2 * radius * np.tan(np.pi / n) + thickness
    parts = []
    for k in range(n):
        a = 2 * np.pi * k / n
        r = radius - thickness / 2
        parts.append(_box((thickness, length, height), (r * np.cos(a), r * np.sin(a), z0 + height / 2),
                          color, rpy=(0, 0, a)))
    return parts


# ---------------------------------------------------------------------------------------------
# The kinds

def _block(size) -> ObjectModel:
    sx, sy, sz = size
    mass = float(np.clip(500.0 * sx * sy * sz, 0.03, 0.5))
    return ObjectModel((Link("body", (_box(size, (0, 0, sz / 2)),), mass),))


def _cup(size) -> ObjectModel:
    w, h = size
    # a thick bottom: falling particles must not tunnel through it; 8 mm walls: the squeezing
    # fingers sink about 3.7 mm into a compliant wall, and past a 5 mm wall's mid-plane the
    # hydroelastic force turns inwards (measured: a side-grasped cup stayed hooked on a finger
    # after release and was dragged off the pad in 2 of 20 compose_pour_then_place episodes)
    t, base = 0.008, 0.012
    parts = [_box((w, w, base), (0, 0, base / 2))]
    zc = base + (h - base) / 2
    for s in (-1, 1):
        parts.append(_box((t, w, h - base), (s * (w - t) / 2, 0, zc)))
        parts.append(_box((w - 2 * t, t, h - base), (0, s * (w - t) / 2, zc)))
    inner = (w - 2 * t) / 2
    return ObjectModel((Link("body", tuple(parts), 0.08),),
                       interior=Interior("body", (0, 0, zc), (inner, inner, (h - base) / 2)))


def _bowl(size) -> ObjectModel:
    r, h = size
    t = 0.008
    parts = [_cyl(r, t, (0, 0, t / 2))] + _ring(r, h - t, t, t, 12)
    inner = (r - t) * 0.7
    return ObjectModel((Link("body", tuple(parts), 0.3),),
                       interior=Interior("body", (0, 0, t + (h - t) / 2 + 0.01), (inner, inner, (h - t) / 2 + 0.01)))


def _jar(size) -> ObjectModel:
    r, h = size
    t = 0.006
    parts = [_cyl(r, t, (0, 0, t / 2))] + _ring(r, h - t, t, t, 10)
    inner = (r - t) * 0.7
    return ObjectModel((Link("body", tuple(parts), 0.3),),
                       interior=Interior("body", (0, 0, t + (h - t) / 2), (inner, inner, (h - t) / 2)))


def _lid(size) -> ObjectModel:
    r, h = size
    knob = 0.022
    parts = (_cyl(r, h, (0, 0, h / 2)), _box((0.02, 0.06, knob), (0, 0, h + knob / 2)))
    return ObjectModel((Link("body", parts, 0.06),))


def _bottle(size) -> ObjectModel:
    r, h = size
    body = 0.7 * h
    neck = h - body
    parts = (_cyl(r, body, (0, 0, body / 2)), _cyl(0.4 * r, neck, (0, 0, body + neck / 2)))
    return ObjectModel((Link("body", parts, 0.25),))


def _rack(size) -> ObjectModel:
    inner, h = size  # one pocket's inner width, wall height
    t, base = 0.008, 0.01
    wx = inner + 2 * t          # outer depth (x)
    wy = 2 * inner + 3 * t      # outer width (y), two pockets side by side
    zc = base + h / 2
    parts = [_box((wx, wy, base), (0, 0, base / 2))]
    for s in (-1, 1):
        parts.append(_box((t, wy, h), (s * (wx - t) / 2, 0, zc)))
    for y in (-(wy - t) / 2, 0.0, (wy - t) / 2):
        parts.append(_box((inner, t, h), (0, y, zc)))
    return ObjectModel((Link("body", tuple(parts), 0.5),),
                       interior=Interior("body", (0, 0, base + h / 2 + 0.02), (inner / 2, wy / 2 - t, h / 2 + 0.02)))


def _pad(size) -> ObjectModel:
    sx, sy = size
    return ObjectModel((Link("body", (_box((sx, sy, 0.002), (0, 0, 0.001)),), 0.1),))


def _marker(size) -> ObjectModel:
    (r,) = size
    parts = (_cyl(r, 0.002, (0, 0, 0.001), collide=False),
             _cyl(r * 0.4, 0.0025, (0, 0, 0.00125), (1, 1, 1, 1), collide=False))
    return ObjectModel((Link("body", parts, 0.05),))


def _button(size) -> ObjectModel:
    r, travel = size
    house = 0.03
    base = Link("base", (_box((2.6 * r, 2.6 * r, house), (0, 0, house / 2), _DARK),), 0.5)
    cap = Link("cap", (_cyl(r, 0.02, (0, 0, 0.005)),), 0.02)
    joint = Articulation("prismatic", "cap", RigidTransform([0, 0, house]), (0, 0, 1),
                         lower=-travel, upper=0.0, closed=0.0, open=-travel, damping=5.0)
    return ObjectModel((base, cap), joint, gravity=False)


def _tap(size) -> ObjectModel:
    post_h, lever = size
    base = Link("base", (
        _box((0.05, 0.05, post_h), (0, 0, post_h / 2), _METAL),
        _box((0.09, 0.025, 0.02), (-0.045, 0, post_h - 0.03), _METAL),  # spout towards the robot
        _box((0.02, 0.02, 0.03), (-0.08, 0, post_h - 0.05), _METAL),
    ), 1.0)
    handle = Link("lever", (_cyl(0.015, 0.02, (0, 0, 0.01)),
                            _box((0.02, lever, 0.015), (0, lever / 2, 0.012))), 0.05)
    joint = Articulation("revolute", "lever", RigidTransform([0, 0, post_h]), (0, 0, 1),
                         lower=0.0, upper=np.pi / 2, closed=0.0, open=np.pi / 2, damping=0.05)
    return ObjectModel((base, handle), joint)


def _drawer(size) -> ObjectModel:
    depth, width, height = size
    t = 0.01
    shell = [
        _box((depth, width, t), (0, 0, t / 2), _WOOD),
        _box((depth, width, t), (0, 0, height - t / 2), _WOOD),
        _box((t, width, height - 2 * t), ((depth - t) / 2, 0, height / 2), _WOOD),
    ]
    for s in (-1, 1):
        shell.append(_box((depth, t, height - 2 * t), (0, s * (width - t) / 2, height / 2), _WOOD))
    cab = Link("cabinet", tuple(shell), 3.0)
    # The drawer link frame sits on the cabinet floor at the cabinet's centre.
    dd, dw, dh = depth - 2 * t, width - 2 * t - 0.004, height - 2 * t - 0.012
    tray = [_box((dd, dw, t), (0, 0, t / 2))]
    for s in (-1, 1):
        tray.append(_box((dd, t, dh - t), (0, s * (dw - t) / 2, t + (dh - t) / 2)))
    tray.append(_box((t, dw, dh - t), ((dd - t) / 2, 0, t + (dh - t) / 2)))
    tray.append(_box((t, width - 0.004, height - 2 * t - 0.004), (-(depth - t) / 2, 0, (height - 2 * t) / 2)))
    # A vertical handle bar on two standoffs: grasped from above, fingers closing along y.
    standoff, zh, bar = 0.04, (height - 2 * t) / 2, 0.07
    tray.append(_box((0.015, 0.015, bar), (-depth / 2 - standoff, 0, zh), _METAL))
    for s in (-1, 1):
        tray.append(_box((standoff, 0.012, 0.012), (-depth / 2 - standoff / 2, 0, zh + s * (bar / 2 - 0.006)), _METAL))
    drawer = Link("drawer", tuple(tray), 0.4)
    travel = 0.8 * depth
    joint = Articulation("prismatic", "drawer", RigidTransform([0, 0, t]), (-1, 0, 0),
                         lower=0.0, upper=travel, closed=0.0, open=travel, damping=4.0)
    interior = Interior("drawer", (t / 2, 0, t + (dh - t) / 2), ((dd - 3 * t) / 2, (dw - 2 * t) / 2, (dh - t) / 2))
    return ObjectModel((cab, drawer), joint, interior)


def _grill(size) -> ObjectModel:
    sx, sy, sz = size
    parts = [_box((sx, sy, sz - 0.006), (0, 0, (sz - 0.006) / 2))]
    n = 7
    for k in range(n):
        y = -sy / 2 + 0.01 + k * (sy - 0.02) / (n - 1)
        parts.append(_box((sx - 0.02, 0.01, 0.006), (0, y, sz - 0.003), _METAL))
    return ObjectModel((Link("body", tuple(parts), 3.0),))


def _steak(size) -> ObjectModel:
    sx, sy, sz = size
    return ObjectModel((Link("body", (_box(size, (0, 0, sz / 2)),), 0.15),))


def _chicken(size) -> ObjectModel:
    a, b, c = size
    return ObjectModel((Link("body", (Part(Ellipsoid(a, b, c), RigidTransform([0, 0, c])),), 0.15),))


def _broom(size) -> ObjectModel:
    length, head_w = size
    head_h, r = 0.05, 0.012
    zc = head_h - r - 0.004
    parts = (
        _box((0.04, head_w, head_h), (length / 2 - 0.02, 0, head_h / 2), _DARK),
        _cyl(r, length - 0.04, (-0.02, 0, zc), rpy=(0, np.pi / 2, 0)),
        _box((0.02, 0.03, zc - r), (-length / 2 + 0.01, 0, (zc - r) / 2)),  # foot keeps it level
    )
    return ObjectModel((Link("body", parts, 0.15),))


def _dustpan(size) -> ObjectModel:
    sx, sy = size
    t, h = 0.006, 0.05
    parts = [_box((sx, sy, 0.003), (0, 0, 0.0015)), _box((t, sy, h), ((sx - t) / 2, 0, h / 2))]
    for s in (-1, 1):
        parts.append(_box((sx, t, h), (0, s * (sy - t) / 2, h / 2)))
    return ObjectModel((Link("body", tuple(parts), 0.3),),
                       interior=Interior("body", (0, 0, 0.003 + h / 2), ((sx - t) / 2, (sy - 2 * t) / 2, h / 2)))


def _debris(size) -> ObjectModel:
    sx, sy, sz = size
    return ObjectModel((Link("body", (_box(size, (0, 0, sz / 2)),), 0.04),))  # 10 g was blown away by a broom push


KINDS: dict[str, Kind] = {k.name: k for k in [
    Kind("block", "block", True, (0.05, 0.05, 0.05), "(x, y, z) edge lengths", "red", _block),
    Kind("cup", "cup", True, (0.065, 0.09), "(outer width, height)", "blue", _cup, max_particles=12),
    Kind("lid", "lid", True, (0.045, 0.012), "(radius, thickness)", "orange", _lid),
    Kind("bottle", "bottle", True, (0.03, 0.22), "(body radius, height)", "green", _bottle, colorful=False),
    Kind("steak", "meat", True, (0.10, 0.07, 0.02), "(x, y, z) edge lengths", "brown", _steak, colorful=False),
    Kind("chicken", "meat", True, (0.05, 0.035, 0.022), "(x, y, z) semi-axes", "orange", _chicken, colorful=False),
    Kind("broom", "broom", True, (0.32, 0.14), "(length, head width)", "yellow", _broom, colorful=False),
    Kind("debris", "debris", True, (0.025, 0.025, 0.012), "(x, y, z) edge lengths", "gray", _debris, colorful=False),
    Kind("pad", "pad", False, (0.12, 0.12), "(x, y) side lengths", "green", _pad),
    Kind("marker", "marker", False, (0.03,), "(radius,)", "magenta", _marker),
    Kind("grill", "grill", False, (0.30, 0.20, 0.07), "(x, y, z) outer size", "black", _grill, colorful=False),
    Kind("rack", "rack", False, (0.075, 0.07), "(pocket inner width, wall height)", "brown", _rack, colorful=False),
    Kind("dustpan", "dustpan", False, (0.16, 0.20), "(depth, width)", "blue", _dustpan),
    Kind("jar", "jar", False, (0.04, 0.09), "(outer radius, height)", "cyan", _jar),
    Kind("bowl", "bowl", False, (0.09, 0.05), "(outer radius, height)", "white", _bowl),
    Kind("button", "button", False, (0.025, 0.012), "(cap radius, travel)", "red", _button),
    Kind("tap", "tap", False, (0.14, 0.09), "(post height, lever length)", "gray", _tap, colorful=False),
    Kind("drawer", "drawer", False, (0.22, 0.24, 0.14), "(depth, width, height) of the cabinet", "brown", _drawer, colorful=False),
]}
"""Every object kind by name. Kind names differ from PDDL types only for meat (steak, chicken)."""


def particle_model() -> ObjectModel:
    """A small sphere that containers hold and pour (not a PDDL object)."""
    return ObjectModel((Link("body", (Part(Sphere(PARTICLE_RADIUS), RigidTransform(), PARTICLE_COLOR),), PARTICLE_MASS),))


def table_model(size=(1.3, 1.3, 0.05), x_center: float = 0.35) -> ObjectModel:
    """The table top: its top face at z = 0 of its base frame (which is placed at the table height)."""
    sx, sy, sz = size
    return ObjectModel((Link("body", (_box(size, (x_center, 0, -sz / 2), TABLE_COLOR),), 20.0),))


# ---------------------------------------------------------------------------------------------
# Adding to a plant

@dataclass(frozen=True)
class ContactParams:
    """Contact properties shared by every geometry (see shared notes/panda.md)."""

    friction: float = 1.0
    table_friction: float = 0.6
    hydroelastic_modulus: float = 3e5
    point_stiffness: float = 2e4
    dissipation: float = 5.0           # Hunt-Crossley, s/m
    relaxation_time: float | None = None  # SAP; None: the plant's time step


@dataclass
class AddedObject:
    """Handles of one object in a plant."""

    name: str
    kind: str
    model: ObjectModel
    instance: ModelInstanceIndex
    bodies: dict[str, object]           # link name -> RigidBody
    joint: object | None = None         # PrismaticJoint | RevoluteJoint
    geometry_ids: list = field(default_factory=list)


def _rgba(c) -> Rgba:
    return Rgba(*c)


def proximity_properties(contact: ContactParams, *, compliant: bool, friction: float,
                         resolution_hint: float, relaxation_time: float | None) -> ProximityProperties:
    props = ProximityProperties()
    AddContactMaterial(contact.dissipation, contact.point_stiffness, CoulombFriction(friction, friction), props)
    if compliant:
        AddCompliantHydroelasticProperties(resolution_hint, contact.hydroelastic_modulus, props)
    else:
        AddRigidHydroelasticProperties(resolution_hint, props)
    if relaxation_time is not None:
        props.AddProperty("material", "relaxation_time", relaxation_time)
    return props


def add_object(plant: MultibodyPlant, name: str, model: ObjectModel, *, kind: str, color: RGBA,
               X_WB: RigidTransform, welded: bool, label: RenderLabel, contact: ContactParams,
               compliant: bool | None = None, hydroelastic: bool = True, friction: float | None = None,
               mesh_dir: Path | None = None) -> AddedObject:
    """Add `model` as model instance `name`, its base frame at X_WB (welded, or the default pose
    of a free body). Movable objects are compliant hydroelastic unless `compliant` says otherwise;
    `hydroelastic=False` gives point-contact properties only; merged visual meshes are cached in
    `mesh_dir` (default: the tampil cache dir)."""
    instance = plant.AddModelInstance(name)
    compliant = (not welded) if compliant is None else compliant
    mu = contact.friction if friction is None else friction
    relax = contact.relaxation_time if contact.relaxation_time is not None else plant.time_step() or None
    bodies, gids = {}, []
    for link in model.links:
        body = plant.AddRigidBody(link.name, instance, link_inertia(link))
        bodies[link.name] = body
        for i, part in enumerate(link.parts):
            pname = f"{link.name}_{i}"
            if part.collide:
                hint = max(0.004, float(np.min(_half_extents(part.shape))))
                if isinstance(part.shape, Box) and not compliant:
                    hint = float(2 * np.max(_half_extents(part.shape)))  # no refinement of rigid boxes
                if hydroelastic:
                    props = proximity_properties(contact, compliant=compliant, friction=mu,
                                                 resolution_hint=hint, relaxation_time=relax)
                else:
                    props = ProximityProperties()
                    AddContactMaterial(contact.dissipation, contact.point_stiffness, CoulombFriction(mu, mu), props)
                    if relax is not None:
                        props.AddProperty("material", "relaxation_time", relax)
                gids.append(plant.RegisterCollisionGeometry(body, part.X_LP, part.shape, pname, props))
        for j, (rgba, X_LP, shape) in enumerate(_visuals(link, color, mesh_dir)):
            gi = GeometryInstance(X_LP, shape, f"{link.name}_visual{j}")
            gi.set_illustration_properties(MakePhongIllustrationProperties(rgba.rgba))
            perception = PerceptionProperties()
            perception.AddProperty("phong", "diffuse", rgba)
            perception.AddProperty("label", "id", label)
            gi.set_perception_properties(perception)
            plant.RegisterVisualGeometry(body, gi)
    base = bodies[model.links[0].name]
    if welded:
        plant.WeldFrames(plant.world_frame(), base.body_frame(), X_WB)
    else:
        plant.SetDefaultFloatingBaseBodyPose(base, X_WB)
    joint = None
    if model.articulation is not None:
        a = model.articulation
        frame = plant.AddFrame(_fixed_frame(f"{a.child}_joint_parent", base, a.X_BJ))
        child = bodies[a.child].body_frame()
        if a.type == "prismatic":
            joint = plant.AddJoint(PrismaticJoint(f"{a.child}_joint", frame, child, a.axis, a.lower, a.upper, a.damping))
        else:
            joint = plant.AddJoint(RevoluteJoint(f"{a.child}_joint", frame, child, a.axis, a.lower, a.upper, a.damping))
        joint.set_default_positions([a.closed])
    if not model.gravity:
        plant.set_gravity_enabled(instance, False)
    return AddedObject(name, kind, model, instance, bodies, joint, gids)


def _visuals(link: Link, color: RGBA, mesh_dir: Path | None) -> list[tuple[Rgba, RigidTransform, Shape]]:
    """The link's visual geometry: boxes and cylinders of one colour merged into one OBJ mesh
    (one render actor instead of many: rendering cost is per actor at 128 px)."""
    groups: dict[RGBA, list[Part]] = {}
    out = []
    for part in link.parts:
        if not part.visual:
            continue
        rgba = tuple(part.color or color)
        if isinstance(part.shape, (Box, Cylinder)):
            groups.setdefault(rgba, []).append(part)
        else:
            out.append((_rgba(rgba), part.X_LP, part.shape))
    for rgba, parts in groups.items():
        if len(parts) == 1:
            out.append((_rgba(rgba), parts[0].X_LP, parts[0].shape))
        else:
            out.append((_rgba(rgba), RigidTransform(), _merged_mesh(parts, mesh_dir)))
    return out


def _part_triangles(part: Part, segments: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (n,3), normals (n,3), triangles (m,3)) of a box or cylinder part, in the link frame."""
    if isinstance(part.shape, Box):
        h = _half_extents(part.shape)
        verts, norms, tris = [], [], []
        for axis in range(3):
            for sign in (-1.0, 1.0):
                n = np.zeros(3)
                n[axis] = sign
                u, v = [a for a in range(3) if a != axis]
                base = len(verts)
                for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                    p = np.zeros(3)
                    p[axis], p[u], p[v] = sign * h[axis], du * h[u], dv * h[v]
                    verts.append(p)
                    norms.append(n)
                quad = [(0, 1, 2), (0, 2, 3)]
                flip = np.dot(np.cross(np.eye(3)[u], np.eye(3)[v]), n) < 0
                tris += [(base + a, base + c, base + b) if flip else (base + a, base + b, base + c) for a, b, c in quad]
        V, N, T = np.array(verts), np.array(norms), np.array(tris)
    else:
        r, half = part.shape.radius(), part.shape.length() / 2
        ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        ring = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
        radial = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(segments)])
        V = [np.column_stack([ring, np.full(segments, -half)]), np.column_stack([ring, np.full(segments, half)])]
        N = [radial, radial]
        T = []
        for k in range(segments):
            k2 = (k + 1) % segments
            T += [(k, k2, segments + k2), (k, segments + k2, segments + k)]
        for z, sign in ((-half, -1.0), (half, 1.0)):
            base = 2 * segments + (0 if sign < 0 else segments + 1)
            V.append(np.vstack([np.column_stack([ring, np.full(segments, z)]), [[0, 0, z]]]))
            N.append(np.tile([0, 0, sign], (segments + 1, 1)))
            c = base + segments
            for k in range(segments):
                k2 = (k + 1) % segments
                T.append((c, base + k, base + k2) if sign > 0 else (c, base + k2, base + k))
        V, N, T = np.vstack(V), np.vstack(N), np.array(T)
    R, p = part.X_LP.rotation().matrix(), part.X_LP.translation()
    return V @ R.T + p, N @ R.T, T


def _merged_mesh(parts: list[Part], folder: Path | None = None):
    """One OBJ of all `parts`, cached by content under the tampil cache dir (written atomically)."""
    import hashlib
    import os
    import tempfile

    from pydrake.geometry import Mesh

    from sim.assets import default_cache_dir

    lines, offset = [], 0
    for part in parts:
        V, N, T = _part_triangles(part)
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V]
        lines += [f"vn {x:.5f} {y:.5f} {z:.5f}" for x, y, z in N]
        lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in (T + offset + 1)]
        offset += len(V)
    text = "\n".join(lines) + "\n"
    folder = Path(folder) if folder is not None else default_cache_dir() / "meshes"
    path = folder / f"{hashlib.sha256(text.encode()).hexdigest()[:20]}.obj"
    if not path.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".mesh-", suffix=".obj", dir=folder)
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return Mesh(str(path))


def _fixed_frame(name, body, X_BF):
    from pydrake.multibody.tree import FixedOffsetFrame

    return FixedOffsetFrame(name, body.body_frame(), X_BF)


def link_inertia(link: Link) -> SpatialInertia:
    """Link mass spread over its collision parts in proportion to their volume."""
    parts = [p for p in link.parts if p.collide] or list(link.parts)
    unit = [CalcSpatialInertia(p.shape, 1.0) for p in parts]
    volume = sum(u.get_mass() for u in unit)
    total = SpatialInertia.Zero()
    for p, u in zip(parts, unit):
        M = CalcSpatialInertia(p.shape, link.mass / volume)
        total += M.ReExpress(p.X_LP.rotation()).Shift(-p.X_LP.translation())
    return total


def kind(name: str) -> Kind:
    try:
        return KINDS[name]
    except KeyError:
        raise ValueError(f"unknown object kind {name!r}; known: {', '.join(sorted(KINDS))}") from None


@lru_cache(maxsize=None)
def nominal_height(pddl_type: str) -> float:
    """m: how tall objects of `pddl_type` stand at their kinds' default sizes (the vertical span of their
    parts' boxes; the least over the kinds of that type); ValueError for a type no kind has."""
    heights = []
    for k in KINDS.values():
        if k.pddl_type == pddl_type:
            z = np.concatenate(list(k.build(k.default_size).link_corners().values()))[:, 2]
            heights.append(float(z.max() - z.min()))
    if not heights:
        raise ValueError(f"no object kind has PDDL type {pddl_type!r}")
    return min(heights)


def resolve_color(color: str | Sequence[float]) -> RGBA:
    """A palette name or an RGB(A) sequence in [0, 1] -> RGBA tuple."""
    if isinstance(color, str):
        if color not in PALETTE:
            raise ValueError(f"unknown colour {color!r}; known: {', '.join(PALETTE)}")
        return PALETTE[color]
    values = tuple(float(c) for c in color)
    if len(values) not in (3, 4) or not all(0.0 <= c <= 1.0 for c in values):
        raise ValueError(f"a colour must be a palette name or 3-4 numbers in [0, 1], got {color!r}")
    return values + (1.0,) * (4 - len(values))
