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

import numpy as np

from planner import Literal
from sim.scene import ObjectSpec, Pose, SceneSpec
from sim.tasks.base import Task, TaskError, _with
from sim.tasks.library import L, MeatOffGrill, _segment_clear


class Composition(Task):
    """A task whose solution is whatever the planner finds from the nominal start state."""

    max_distractors = 0
    placement_tries = 20
    """Crowded compositions (the kitchen's ten objects) cannot always be placed from one seed: the
    scene of seed s is the first of random scenes (s, 0), (s, 1), ... that places every object."""

    def scene(self, seed):
        err = None
        for k in range(self.placement_tries):
            try:
                return super().scene(seed if k == 0 else int(np.random.default_rng([seed, 23, k]).integers(2**31)))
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

    def arrange(self, scene, seed):
        grill = MeatOffGrill().arrange(scene, seed)
        return SceneSpec(tuple(o for o in grill.objects if o.kind != "chicken"), scene.robot_q, scene.gripper,
                         scene.table_height)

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
        n = int(np.random.default_rng([seed, 13]).integers(3, 7))
        return _with(_with(scene, "cup1", particles=n), "cup2", particles=0)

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
                                               and _segment_clear(behind, (x, y), o, self.clearance) for o in others)):
                pad = scene.object("pad1").pose
                return _with(scene, "pad1", pose=Pose(round(float(x), 4), round(float(y), 4), pad.z, pad.yaw))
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
        from sim.scene import _overlap, _rectangle, footprint
        scene = _with(scene, "drawer1", size=self.drawer_size)
        rects = [_rectangle(*footprint(o), o.pose.x, o.pose.y, o.pose.yaw) for o in scene.objects]
        if any(_overlap(rects[0], r) for r in rects[1:]):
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


def _stack(scene: SceneSpec, names: list[str]) -> SceneSpec:
    """Stack `names` bottom-up on the first one's spot (each yaw kept, a little offset jitter-free)."""
    base = scene.object(names[0])
    z = 0.0
    for i, name in enumerate(names):
        spec = scene.object(name)
        if i:
            scene = _with(scene, name, pose=Pose(base.pose.x, base.pose.y, round(z, 4), spec.pose.yaw))
        z += spec.resolved_size[2]
    return scene


COMPOSITIONS: dict[str, Task] = {t.name: t() for t in (
    ComposeBowlThenButton, ComposeKitchen, ComposePourThenPlace, ComposeStackFive, ComposeBowlTwoBlocks,
    ComposeStackFour, ComposeSlideThenJar, ComposeDrawerThenPut, ComposeButtonThenStack)}
