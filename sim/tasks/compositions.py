"""Compositions: multi-action tasks that chain the skills of the eleven tasks.

Each is a `Task` (seeded scene, goal, success check) runnable by name like the eleven; its
plan comes from the planner on the grounded start state (`solution` is the plan from the
nominal start). The first four are the `planner/domains/tabletop/compose_*.pddl` problems (same
goals; scene objects are named kind + index, so the pddl file's `steak` is `steak1` and its
`target` pad is `pad1`); the others mix object kinds: a container holding two objects, a stack of
four, a slide then a lid, a fixture used before a pick (drawer, button).

`GoalTask(kinds, goal)` is the same for any composition typed on the command line.
"""
from __future__ import annotations

import functools

import numpy as np

from planner import Literal
from sim.scene import ObjectSpec, Pose, SceneSpec
from sim.tasks.base import SceneVariation, Task, TaskError, replace_object
from sim.tasks.library import L, MeatOffGrill, fill_cups, segment_clear


class Composition(Task):
    """A task whose solution is whatever the planner finds from the nominal start state."""

    max_distractors = 0
    placement_tries = 20
    """Crowded compositions (the kitchen's ten objects) cannot always be placed from one seed: the
    scene of seed s is the first of random scenes (s, 0), (s, 1), ... that places every object."""

    def scene(self, seed, variation: SceneVariation = SceneVariation()):
        err = None
        for k in range(self.placement_tries):
            try:
                return super().scene(seed if k == 0 else int(np.random.default_rng([seed, 23, k]).integers(2**31)),
                                     variation)
            except TaskError as e:
                err = e
        raise TaskError(f"{self.name}(seed={seed}): no placement in {self.placement_tries} tries ({err})")

    def solution(self, scene):
        from sim.tasks.base import nominal_plan
        return nominal_plan(self, scene)


class ComposeBowlThenButton(Composition):
    name = "compose_bowl_then_button"
    description = "put block1 into the bowl, then press the button"
    kinds = ("block", "block", "bowl", "button")

    def goal(self, scene):
        return [L("in", "block1", "bowl1"), L("open", "button1")]


class ComposeKitchen(Composition):
    name = "compose_kitchen"
    description = ("steak off the grill, lid on the jar, tap on, drawer open, block1 slid onto the pad, "
                   "block2 on block1, button pressed")
    kinds = ("grill", "drawer", "tap", "jar", "lid", "pad", "block", "block", "button")

    fixtures = {"drawer1": ((0.66, 0.71), (-0.32, -0.29)), "grill1": ((0.52, 0.64), (0.30, 0.34)),
                "tap1": ((0.65, 0.70), (-0.04, 0.08))}
    """Fixture regions (x, y) along the back and the sides (drawer and grill swap sides with the
    seed); the small objects (and the flat button) go in front of them, the pad where block1's
    push is clear."""
    movables = ("block1", "jar1", "lid1", "block2", "button1")
    distance = (0.14, 0.24)   # m from block1 to the pad, as in slide_block_to_target
    clearance = (0.09, 0.04)  # m from the push's line (behind block1 to the pad) to another footprint:
    low = 0.06                # one taller than this meets the hand's body (20 cm across), a lower one the fingers
    tries = 200

    def scene(self, seed, variation: SceneVariation = SceneVariation()):
        """Colours and sizes from a random scene of the small objects (ten objects rarely fit a
        random placement), every pose from `arrange` (its first of `tries` layouts that fits)."""
        from sim.scene import HELDOUT_COLORS, random_scene
        if variation.extra_distractors:
            raise TaskError(f"{self.name}: the kitchen's layout has no room for extra distractors")
        small = random_scene(seed, ("jar", "lid", "pad", "block", "block", "button"),
                             colors=HELDOUT_COLORS if variation.colors == "heldout" else None)
        big = {k: ObjectSpec(k, f"{k}1", Pose(0.5, 0.0)) for k in ("grill", "drawer", "tap")}
        objs = tuple(big[k] if k in big else small.object(f"{k}{2 if k == 'block' and i == 7 else 1}")
                     for i, k in enumerate(self.kinds))
        scene = SceneSpec(objs, small.robot_q, small.gripper, small.table_height)
        for k in range(self.tries):
            try:
                return self.arrange(scene, seed, k)
            except TaskError as e:
                err = e
        raise TaskError(f"{self.name}(seed={seed}): no layout in {self.tries} tries ({err})")

    def arrange(self, scene, seed, attempt=0):
        rng = np.random.default_rng([seed, 29, attempt])
        side = float(rng.choice([-1.0, 1.0]))
        layout = Layout(scene, self.clearance, self.low)
        for name, (xs, ys) in self.fixtures.items():
            s = side if name in ("drawer1", "grill1") else 1.0
            if not any(layout.put(name, rng.uniform(*xs), s * rng.uniform(*ys), rng.uniform(-0.1, 0.1)) for _ in range(100)):
                raise TaskError(f"{self.name}(seed={seed}): no place for {name}")
        for name in self.movables:   # block1 first, where the pad finds a place
            far, margin = (0.64, 0.0) if name == "button1" else (0.60, 0.01)   # the button is pressed from above
            for _ in range(500):
                x, y = rng.uniform(0.30, far), rng.uniform(-0.3, 0.3)
                if 0.38 <= np.hypot(x, y) <= far and layout.put(name, x, y, rng.uniform(-np.pi, np.pi), margin=margin):
                    if name != "block1" or layout.pad_for_push("block1", "pad1", rng, self.distance):
                        break
                    layout.remove(name)
            else:
                raise TaskError(f"{self.name}(seed={seed}): no place for {name}" + " and the pad" * (name == "block1"))
        scene = layout.scene
        steak = next(o for o in MeatOffGrill().arrange(scene, seed).objects if o.kind == "steak")
        return SceneSpec(scene.objects + (steak,), scene.robot_q, scene.gripper, scene.table_height)

    def goal(self, scene):
        return [L("ground", "steak1"), L("open", "jar1", negated=True), L("on", "lid1", "jar1"),
                L("open", "tap1"), L("open", "drawer1"), L("on", "block1", "pad1"), L("on", "block2", "block1"),
                L("open", "button1")]


class ComposePourThenPlace(Composition):
    name = "compose_pour_then_place"
    description = "pour cup1's particles into cup2, then put cup1 on the pad"
    kinds = ("cup", "cup", "pad")
    reach = (0.45, 0.66)

    def arrange(self, scene, seed):
        return fill_cups(scene, seed)

    def goal(self, scene):
        return [L("empty", "cup2", negated=True), L("on", "cup1", "pad1")]


class ComposeStackFive(Composition):
    name = "compose_stack_five"
    description = "unstack two towers (block2 on block1; block5 on block4 on block3) into one: 1 on 2 on 3 on 4 on 5"
    kinds = ("block",) * 5

    def arrange(self, scene, seed):
        return _stack(_stack(scene, ["block1", "block2"]), ["block3", "block4", "block5"])

    def goal(self, scene):
        return [L("on", "block4", "block5"), L("on", "block3", "block4"), L("on", "block2", "block3"),
                L("on", "block1", "block2")]


class ComposeBowlTwoBlocks(Composition):
    name = "compose_bowl_two_blocks"
    description = "put both blocks into the bowl"
    kinds = ("block", "block", "bowl")

    def goal(self, scene):
        return [L("in", "block1", "bowl1"), L("in", "block2", "bowl1")]


class ComposeStackFour(Composition):
    name = "compose_stack_four"
    description = "a tower of four: block2 on block1, block3 on block2, block4 on block3"
    kinds = ("block",) * 4

    def goal(self, scene):
        return [L("on", "block2", "block1"), L("on", "block3", "block2"), L("on", "block4", "block3")]


class ComposeSlideThenJar(Composition):
    name = "compose_slide_then_jar"
    description = "slide block1 onto the pad, then close the jar with the lid"
    kinds = ("block", "pad", "lid", "jar")
    distance = (0.14, 0.24)   # m from block1's centre to the pad's, as in slide_block_to_target
    clearance = 0.17          # m from the push's line to another object's centre: the hand is 20 cm across it

    def arrange(self, scene, seed):
        """The pad at `distance` from block1 (as slide_block_to_target places it) where the pushing
        hand's way, from behind the block to the pad, passes clear of the lid and the jar."""
        rng = np.random.default_rng([seed, 17])
        b = scene.object("block1").pose
        others = [o.pose for o in scene.objects if o.name not in ("block1", "pad1")]
        for _ in range(500):
            a, d = rng.uniform(-np.pi, np.pi), rng.uniform(*self.distance)
            u = np.array([np.cos(a), np.sin(a)])
            x, y = b.x + d * u[0], b.y + d * u[1]
            behind = Pose(b.x - 0.07 * u[0], b.y - 0.07 * u[1])
            if (self.reach[0] <= np.hypot(x, y) <= self.reach[1] and np.hypot(behind.x, behind.y) <= self.reach[1] + 0.04
                    and abs(y) <= 0.35 and all(np.hypot(x - o.x, y - o.y) > 0.13
                                               and segment_clear(behind, (x, y), o, self.clearance) for o in others)):
                pad = scene.object("pad1").pose
                return replace_object(scene, "pad1", pose=Pose(round(float(x), 4), round(float(y), 4), pad.z, pad.yaw))
        raise TaskError(f"{self.name}(seed={seed}): no place for the pad")

    def goal(self, scene):
        return [L("on", "block1", "pad1"), L("on", "lid1", "jar1"), L("open", "jar1", negated=True)]


class ComposeDrawerThenPut(Composition):
    name = "compose_drawer_then_put"
    description = "open the drawer, then put the block into it"
    kinds = ("drawer", "block")
    reach = (0.45, 0.72)
    drawer_size = (0.22, 0.30, 0.14)
    """Wider than the default (0.24): its tray (25.6 cm inside) takes the Panda's hand (20 cm
    across the fingers), so a block is let go just above the floor instead of dropped from above
    the side walls (it bounces and tumbles)."""

    def arrange(self, scene, seed):
        from sim.scene import overlap, rectangle, footprint
        scene = replace_object(scene, "drawer1", size=self.drawer_size)
        rects = [rectangle(*footprint(o), o.pose.x, o.pose.y, o.pose.yaw) for o in scene.objects]
        if any(overlap(rects[0], r) for r in rects[1:]):
            raise TaskError(f"{self.name}(seed={seed}): the wide drawer overlaps another object")
        return scene

    def goal(self, scene):
        return [L("open", "drawer1"), L("in", "block1", "drawer1")]


class ComposeButtonThenStack(Composition):
    name = "compose_button_then_stack"
    description = "press the button, then stack block2 on block1 and put the lid on block2"
    kinds = ("button", "block", "block", "lid")

    def goal(self, scene):
        return [L("open", "button1"), L("on", "block2", "block1"), L("on", "lid1", "block2")]


class GoalTask(Composition):
    """A composition typed on the command line: a seeded random scene of `kinds`, a goal."""

    name = "custom"

    def __init__(self, kinds: tuple[str, ...], goal: list[Literal], name: str = "custom"):
        self.kinds = tuple(kinds)
        self._goal = list(goal)
        self.name = name
        self.description = " ".join(map(str, goal))

    def goal(self, scene):
        return list(self._goal)


class Layout:
    """Footprints put on the table one by one (`put`), each clear of those put before and of the ways
    kept free (`keep_free`: the line a pushing hand or a broom passes over), by a clearance that
    depends on the object's height (a tall one meets the hand's body, a low one the fingers)."""

    def __init__(self, scene: SceneSpec, clearance: tuple[float, float] = (0.09, 0.04), low: float = 0.06):
        self.scene = scene
        self.placed: dict[str, np.ndarray] = {}
        self.ways: list[tuple[np.ndarray, float | None]] = []
        self.clear = {o.name: clearance[_height(_unposed(o)) <= low] for o in scene.objects}
        self.prints = {o.name: _footprint(_unposed(o)) for o in scene.objects}

    def rectangle(self, name: str, x: float, y: float, yaw: float, margin: float = 0.0) -> np.ndarray:
        from sim.scene import rectangle
        lo, hi = self.prints[name]
        return rectangle(lo - margin, hi + margin, x, y, yaw)

    def fits(self, name: str, rect: np.ndarray) -> bool:
        """Whether `rect` (of `name`) overlaps nothing put and keeps clear of every way."""
        from sim.scene import overlap
        if any(overlap(rect, r) for r in self.placed.values()):
            return False
        return all(_rect_distance(way, rect) > (self.clear[name] if c is None else c) for way, c in self.ways)

    def put(self, name: str, x: float, y: float, yaw: float, margin: float = 0.0) -> bool:
        """Place `name` at (x, y, yaw) (its footprint grown by `margin`) if it fits; whether it did."""
        rect = self.rectangle(name, x, y, yaw, margin)
        if not self.fits(name, rect):
            return False
        z = self.scene.object(name).pose.z
        self.scene = replace_object(self.scene, name, pose=Pose(round(float(x), 4), round(float(y), 4), z, round(float(yaw), 4)))
        self.placed[name] = rect
        return True

    def remove(self, name: str) -> None:
        del self.placed[name]

    def way_clear(self, points: np.ndarray, clearance: float | None = None, exclude: tuple[str, ...] = ()) -> bool:
        """Whether every footprint put (but those in `exclude`) keeps its clearance (or `clearance`) from `points`."""
        return all(_rect_distance(points, r) > (self.clear[n] if clearance is None else clearance)
                   for n, r in self.placed.items() if n not in exclude)

    def keep_free(self, points: np.ndarray, clearance: float | None = None) -> None:
        """Footprints put from now on keep their clearance (or `clearance`) from `points` (N, 2)."""
        self.ways.append((np.asarray(points, float), clearance))

    def pad_for_push(self, block: str, pad: str, rng: np.random.Generator, distance: tuple[float, float],
                     reach: tuple[float, float] = (0.38, 0.62), max_y: float = 0.3, behind_reach: float = 0.66,
                     tries: int = 40) -> bool:
        """Put `pad` at `distance` from the placed `block` where the push's way (from behind the block
        to the pad) keeps every footprint's clearance, and keep that way free; whether it found a place."""
        b = self.scene.object(block).pose
        for _ in range(tries):
            a, d = rng.uniform(-np.pi, np.pi), rng.uniform(*distance)
            u = np.array([np.cos(a), np.sin(a)])
            x, y = b.x + d * u[0], b.y + d * u[1]
            behind = np.array([b.x, b.y]) - 0.07 * u
            if not (reach[0] <= np.hypot(x, y) <= reach[1] and abs(y) <= max_y and np.hypot(*behind) <= behind_reach):
                continue
            line = np.linspace(behind, (x, y), 12)
            if self.way_clear(line, exclude=(block,)) and self.put(pad, x, y, self.scene.object(pad).pose.yaw, margin=0.01):
                self.keep_free(line)
                return True
        return False


def _unposed(spec: ObjectSpec) -> ObjectSpec:
    return ObjectSpec(spec.kind, spec.name, Pose(0.0, 0.0), spec.color, spec.size, spec.joint, spec.particles)


@functools.lru_cache(maxsize=256)
def _height(spec: ObjectSpec) -> float:
    return max(float(c[:, 2].max()) for c in spec.model().link_corners().values())


@functools.lru_cache(maxsize=256)
def _footprint(spec: ObjectSpec):
    from sim.scene import footprint
    return footprint(spec)


def _rect_distance(points: np.ndarray, rect: np.ndarray) -> float:
    """Least distance from `points` (N, 2) to the rectangle `rect` (4, 2 corners in order)."""
    o, ex, ey = rect[0], rect[1] - rect[0], rect[3] - rect[0]
    u = (points - o) @ ex / (ex @ ex)
    v = (points - o) @ ey / (ey @ ey)
    du = np.maximum(np.maximum(-u, u - 1), 0) * np.linalg.norm(ex)
    dv = np.maximum(np.maximum(-v, v - 1), 0) * np.linalg.norm(ey)
    return float(np.hypot(du, dv).min())


def _stack(scene: SceneSpec, names: list[str]) -> SceneSpec:
    """Stack `names` bottom-up on the first one's spot (each yaw kept, a little offset jitter-free)."""
    base = scene.object(names[0])
    z = 0.0
    for i, name in enumerate(names):
        spec = scene.object(name)
        if i:
            scene = replace_object(scene, name, pose=Pose(base.pose.x, base.pose.y, round(z, 4), spec.pose.yaw))
        z += spec.resolved_size[2]
    return scene


COMPOSITIONS: dict[str, Task] = {t.name: t() for t in (
    ComposeBowlThenButton, ComposeKitchen, ComposePourThenPlace, ComposeStackFive, ComposeBowlTwoBlocks,
    ComposeStackFour, ComposeSlideThenJar, ComposeDrawerThenPut, ComposeButtonThenStack)}
