"""Scene specification: a typed, serialisable (YAML / JSON) description of one tabletop scene.

A scene lists objects (kind from `sim.objects.KINDS`, PDDL name, pose on the table, colour, size,
initial joint state, particles) and the robot's initial posture. `SceneSpec.from_dict` validates
and names the offending field in its error (``objects[2].pose: ...``). `random_scene(seed, ...)`
draws non-overlapping scenes; the same seed always gives the same scene.
"""
from __future__ import annotations

import json
import os
import re
import tempfile
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from sim import objects as lib

HOME_Q = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
"""The Panda's ready posture: hand about 0.3 m in front of the base, 0.5 m above the table."""
GRIPPER_MAX = 0.08
WORKSPACE_X = (0.30, 0.75)   # where random scenes put object centres (reachable top-down)
WORKSPACE_Y = (-0.35, 0.35)
TABLE_X = (0.15, 0.90)       # where random scenes keep whole footprints
TABLE_Y = 0.45
RESERVED_NAMES = ("table", "gripper", "robot", "particle", "background")
HELDOUT_COLORS = ("lime", "salmon", "lavender", "gold", "maroon", "sky", "mint", "plum")
TRAIN_COLORS = tuple(c for c in lib.PALETTE if c not in ("white", "black", "gray") + HELDOUT_COLORS)
"""The colours random scenes draw from by default (training); HELDOUT_COLORS are never drawn
unless asked for (`random_scene(colors=HELDOUT_COLORS)`: an evaluation split of unseen colours)."""
_NAME = re.compile(r"^[a-z][a-z0-9_-]*$")


class SceneError(ValueError):
    """A scene specification is invalid; the message names the field."""


@dataclass(frozen=True)
class Pose:
    """Where an object's base frame sits: (x, y) on the table, z = height of its bottom above the
    table top (0 = resting on the table), yaw about the vertical axis (radians)."""

    x: float
    y: float
    z: float = 0.0
    yaw: float = 0.0


@dataclass(frozen=True)
class ObjectSpec:
    kind: str
    name: str
    pose: Pose
    color: str | tuple[float, ...] | None = None  # None: the kind's default colour
    size: tuple[float, ...] | None = None          # None: the kind's default size
    joint: float | None = None                     # articulated kinds: initial state in [0, 1]
    particles: int = 0                             # cups: particles inside at the start

    @property
    def kind_info(self) -> lib.Kind:
        return lib.kind(self.kind)

    @property
    def pddl_type(self) -> str:
        return self.kind_info.pddl_type

    @property
    def resolved_size(self) -> tuple[float, ...]:
        return tuple(self.size) if self.size is not None else self.kind_info.default_size

    @property
    def rgba(self) -> lib.RGBA:
        return lib.resolve_color(self.color if self.color is not None else self.kind_info.default_color)

    def model(self) -> lib.ObjectModel:
        return self.kind_info.build(self.resolved_size)


@dataclass(frozen=True)
class SceneSpec:
    objects: tuple[ObjectSpec, ...]
    robot_q: tuple[float, ...] = HOME_Q
    gripper: float = GRIPPER_MAX  # initial finger opening in metres (0 closed, 0.08 open)
    table_height: float = 0.0

    def __post_init__(self):
        _validate(self)

    def object(self, name: str) -> ObjectSpec:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    # --- serialisation -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return _lists(asdict(self))

    @classmethod
    def from_dict(cls, data: Any, source: str = "scene") -> "SceneSpec":
        if not isinstance(data, dict):
            raise SceneError(f"{source}: expected a mapping, got {type(data).__name__}")
        _no_extra(data, {f.name for f in fields(cls)}, source)
        if "objects" not in data or not isinstance(data["objects"], (list, tuple)):
            raise SceneError(f"{source}.objects: expected a list of objects")
        objs = []
        for i, od in enumerate(data["objects"]):
            where = f"{source}.objects[{i}]"
            if not isinstance(od, dict):
                raise SceneError(f"{where}: expected a mapping")
            _no_extra(od, {f.name for f in fields(ObjectSpec)}, where)
            for key in ("kind", "name", "pose"):
                if key not in od:
                    raise SceneError(f"{where}.{key}: missing")
            pose = od["pose"]
            if isinstance(pose, dict):
                _no_extra(pose, {f.name for f in fields(Pose)}, where + ".pose")
                try:
                    pose = Pose(**{k: float(v) for k, v in pose.items()})
                except (TypeError, ValueError) as err:
                    raise SceneError(f"{where}.pose: {err}") from None
            elif isinstance(pose, (list, tuple)) and 2 <= len(pose) <= 4:
                pose = Pose(*(float(v) for v in pose))
            else:
                raise SceneError(f"{where}.pose: expected {{x, y, z, yaw}} or [x, y, z?, yaw?]")
            color = od.get("color")
            objs.append(ObjectSpec(
                kind=od["kind"], name=od["name"], pose=pose,
                color=tuple(color) if isinstance(color, list) else color,
                size=tuple(od["size"]) if od.get("size") is not None else None,
                joint=od.get("joint"), particles=od.get("particles", 0)))
        kwargs = {k: data[k] for k in ("gripper", "table_height") if k in data}
        if "robot_q" in data:
            kwargs["robot_q"] = tuple(data["robot_q"]) if isinstance(data["robot_q"], list) else data["robot_q"]
        try:
            return cls(objects=tuple(objs), **kwargs)
        except SceneError as err:
            raise SceneError(f"{source}.{err}" if not str(err).startswith(source) else str(err)) from None

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    @classmethod
    def from_yaml(cls, text: str, source: str = "scene") -> "SceneSpec":
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise SceneError(f"{source}: not valid YAML: {err}") from None
        return cls.from_dict(data, source)

    def save(self, path: str | Path) -> None:
        """Write YAML (or JSON for a .json path) atomically."""
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=1) if path.suffix == ".json" else self.to_yaml()
        atomic_write_text(path, text)

    @classmethod
    def load(cls, path: str | Path) -> "SceneSpec":
        path = Path(path)
        text = path.read_text()
        if path.suffix == ".json":
            try:
                return cls.from_dict(json.loads(text), str(path))
            except json.JSONDecodeError as err:
                raise SceneError(f"{path}: not valid JSON: {err}") from None
        return cls.from_yaml(text, str(path))


def atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _lists(value):
    """Tuples -> lists (YAML safe_dump writes no tuples), numpy scalars -> floats, recursively."""
    if isinstance(value, dict):
        return {k: _lists(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_lists(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _no_extra(d: dict, allowed: set[str], where: str) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        raise SceneError(f"{where}.{extra[0]}: unknown field (allowed: {', '.join(sorted(allowed))})")


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not np.isfinite(value):
        raise SceneError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _validate(scene: SceneSpec) -> None:
    q = scene.robot_q
    if not isinstance(q, (tuple, list)) or len(q) != 7:
        raise SceneError(f"robot_q: expected 7 joint angles, got {q!r}")
    for i, v in enumerate(q):
        _number(v, f"robot_q[{i}]")
    g = _number(scene.gripper, "gripper")
    if not 0.0 <= g <= GRIPPER_MAX:
        raise SceneError(f"gripper: opening must be in [0, {GRIPPER_MAX}] m, got {g}")
    _number(scene.table_height, "table_height")
    seen = set()
    for i, o in enumerate(scene.objects):
        w = f"objects[{i}]"
        if not isinstance(o, ObjectSpec):
            raise SceneError(f"{w}: expected an ObjectSpec")
        if not isinstance(o.kind, str) or o.kind not in lib.KINDS:
            raise SceneError(f"{w}.kind: unknown kind {o.kind!r}; known: {', '.join(sorted(lib.KINDS))}")
        if not isinstance(o.name, str) or not _NAME.match(o.name):
            raise SceneError(f"{w}.name: {o.name!r} is not a PDDL name (lower case, letter first)")
        if o.name in RESERVED_NAMES:
            raise SceneError(f"{w}.name: {o.name!r} is reserved")
        if o.name in seen:
            raise SceneError(f"{w}.name: duplicate name {o.name!r}")
        seen.add(o.name)
        for key in ("x", "y", "z", "yaw"):
            _number(getattr(o.pose, key), f"{w}.pose.{key}")
        if not (-0.2 <= o.pose.x <= 1.0 and -0.65 <= o.pose.y <= 0.65):
            raise SceneError(f"{w}.pose: ({o.pose.x}, {o.pose.y}) is off the table")
        if o.pose.z < 0:
            raise SceneError(f"{w}.pose.z: the bottom cannot be below the table top, got {o.pose.z}")
        info = lib.KINDS[o.kind]
        if o.size is not None:
            if len(o.size) != len(info.default_size):
                raise SceneError(f"{w}.size: {o.kind} takes {info.size_doc}, got {list(o.size)}")
            for j, s in enumerate(o.size):
                if not 0.002 <= _number(s, f"{w}.size[{j}]") <= 0.6:
                    raise SceneError(f"{w}.size[{j}]: {s} m is outside [0.002, 0.6]")
        try:
            o.rgba
        except ValueError as err:
            raise SceneError(f"{w}.color: {err}") from None
        model = o.model()
        if o.joint is not None:
            if model.articulation is None:
                raise SceneError(f"{w}.joint: {o.kind} has no joint")
            if not 0.0 <= _number(o.joint, f"{w}.joint") <= 1.0:
                raise SceneError(f"{w}.joint: must be in [0, 1], got {o.joint}")
        if not isinstance(o.particles, int) or isinstance(o.particles, bool) or o.particles < 0:
            raise SceneError(f"{w}.particles: expected a non-negative integer, got {o.particles!r}")
        if o.particles > info.max_particles:
            raise SceneError(f"{w}.particles: {o.kind} holds at most {info.max_particles}, got {o.particles}")


# ---------------------------------------------------------------------------------------------
# Random scenes

def footprint(spec: ObjectSpec) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corners of the object's footprint rectangle in its base frame (x, y), covering its
    links at the closed and the fully open joint state, plus the kind's margin."""
    model = spec.model()
    corners = model.link_corners()
    pts = [c[:, :2] for c in corners.values()]
    a = model.articulation
    if a is not None and a.type == "prismatic":
        pts.append(corners[a.child][:, :2] + np.asarray(a.axis[:2]) * a.open)
    pts = np.concatenate(pts)
    m = spec.kind_info.footprint_margin
    return pts.min(axis=0) - m, pts.max(axis=0) + m


def opening_room(scene: "SceneSpec", hand: float = 0.06, cell: float = 0.06) -> list[tuple[np.ndarray, float]]:
    """Circles ((x, y), r) covering what every drawer sweeps as it opens, and `hand` m more in front
    of it for the hand that pulls it: room to keep free when something is put down on the table."""
    out = []
    for spec in scene.objects:
        a = spec.model().articulation
        if a is None or a.type != "prismatic" or not np.any(a.axis[:2]):
            continue
        lo, hi = footprint(spec)
        d = np.asarray(a.axis[:2], float) * np.sign(a.open - a.closed)
        lo, hi = lo + np.minimum(d, 0) * hand, hi + np.maximum(d, 0) * hand
        n = np.maximum(np.ceil((hi - lo) / cell), 1).astype(int)     # cells of at most `cell` a side
        step = (hi - lo) / n
        c, s_ = np.cos(spec.pose.yaw), np.sin(spec.pose.yaw)
        R = np.array([[c, -s_], [s_, c]])
        for i in range(n[0]):
            for j in range(n[1]):
                centre = lo + (np.array([i, j]) + 0.5) * step
                out.append((R @ centre + [spec.pose.x, spec.pose.y], float(np.linalg.norm(step) / 2)))
    return out


def rectangle(lo, hi, x, y, yaw) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex quadrilaterals (4, 2)."""
    for poly in (a, b):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


DEFAULT_KINDS = ("block", "block", "block", "cup", "bowl")


def random_scene(seed: int, kinds: Sequence[str] = DEFAULT_KINDS, *, colors: Sequence[str] | None = None,
                 particles: tuple[int, int] = (0, 6), size_jitter: float = 0.15, max_tries: int = 2000,
                 reach: tuple[float, float] | None = None) -> SceneSpec:
    """A random non-overlapping scene with one object per entry of `kinds`.

    Names are kind (PDDL type for meat) + index: block1, block2, cup1, ... Colours are distinct
    palette names (for kinds without a natural colour) when enough are available; movable objects get a random yaw, fixtures face the
    robot within +-30 degrees; block sizes vary by +-`size_jitter`; cups get a random number of
    particles in `particles` (inclusive). `reach` = (r_min, r_max): object centres also lie at a
    horizontal distance in [r_min, r_max] from the robot's base (where the arm reaches top-down).
    """
    rng = np.random.default_rng(seed)
    palette = list(colors) if colors is not None else list(TRAIN_COLORS)
    order = rng.permutation(len(palette))
    counts: dict[str, int] = {}
    # Place the largest objects first: rejection sampling succeeds more often.
    specs = []
    for i, k in enumerate(kinds):
        info = lib.kind(k)
        base = info.name
        counts[base] = counts.get(base, 0) + 1
        size = None
        if k == "block":
            size = tuple(round(float(s * (1 + rng.uniform(-size_jitter, size_jitter))), 4) for s in info.default_size)
        color = palette[order[i % len(palette)]] if info.colorful else None
        n = int(rng.integers(particles[0], particles[1] + 1)) if info.max_particles else 0
        specs.append(ObjectSpec(k, f"{base}{counts[base]}", Pose(0.5, 0.0), color, size, None, min(n, info.max_particles)))
    rects = [footprint(s) for s in specs]
    areas = [float(np.prod(hi - lo)) for lo, hi in rects]
    placed: list[np.ndarray] = []
    for idx in np.argsort(areas)[::-1]:
        s, (lo, hi) = specs[idx], rects[idx]
        for _ in range(max_tries):
            x = rng.uniform(*WORKSPACE_X)
            y = rng.uniform(*WORKSPACE_Y)
            yaw = rng.uniform(-np.pi, np.pi) if s.kind_info.movable else rng.uniform(-np.pi / 6, np.pi / 6)
            if reach is not None and not reach[0] <= np.hypot(x, y) <= reach[1]:
                continue
            rect = rectangle(lo, hi, x, y, yaw)
            on_table = np.all(rect[:, 0] >= TABLE_X[0]) and np.all(rect[:, 0] <= TABLE_X[1]) and np.all(np.abs(rect[:, 1]) <= TABLE_Y)
            if on_table and not any(overlap(rect, other) for other in placed):
                break
        else:
            raise SceneError(f"random_scene(seed={seed}): could not place {s.name} without overlap")
        placed.append(rect)
        specs[idx] = ObjectSpec(s.kind, s.name, Pose(round(float(x), 4), round(float(y), 4), 0.0, round(float(yaw), 4)),
                                s.color, s.size, s.joint, s.particles)
    return SceneSpec(objects=tuple(specs))
