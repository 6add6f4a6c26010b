"""The eleven tabletop tasks (goals as in planner/domains/tabletop/<task>.pddl, names from the scene)."""
from __future__ import annotations

import numpy as np

from planner import Action, Atom, Literal
from sim.scene import ObjectSpec, Pose, SceneSpec
from sim.tasks.base import Task, TaskError, replace_object


def segment_clear(start: Pose, end, other: Pose, clearance: float = 0.09) -> bool:
    """Whether `other`'s centre is more than `clearance` from the segment start -> end."""
    p, q, o = np.array([start.x, start.y]), np.asarray(end, float), np.array([other.x, other.y])
    t = np.clip((o - p) @ (q - p) / max(1e-9, (q - p) @ (q - p)), 0.0, 1.0)
    return bool(np.linalg.norm(p + t * (q - p) - o) > clearance)


def sweep_layout(scene: SceneSpec, rng: np.random.Generator, reach: tuple[float, float], where: str,
                 broom: str = "broom1", debris: str = "debris1", dustpan: str = "dustpan1"
                 ) -> tuple[dict[str, Pose], np.ndarray]:
    """A sweep's poses and way. The dustpan to one side, its opening towards the table's middle (the
    sweep runs along y, so the hand behind the broom stays in reach), the debris in front of the
    opening, the broom elsewhere with its head roughly along the sweep (TaskError naming `where` when
    there is no place). The way: (N, 2) points 2 cm or less apart from where the broom's tail starts the
    sweep to the dustpan's centre, the line the broom passes over."""
    side = float(rng.choice([-1.0, 1.0]))
    pan = Pose(round(float(rng.uniform(0.45, 0.58)), 4), round(side * float(rng.uniform(0.22, 0.29)), 4), 0.0,
               round(side * np.pi / 2 + float(rng.uniform(-0.25, 0.25)), 4))
    u = np.array([np.cos(pan.yaw), np.sin(pan.yaw)])          # the sweep: into the opening
    n = np.array([-u[1], u[0]])
    depth = scene.object(dustpan).resolved_size[0]
    d = np.array([pan.x, pan.y]) - u * (depth / 2 + rng.uniform(0.06, 0.09)) + n * rng.uniform(-0.02, 0.02)
    rubbish = Pose(round(float(d[0]), 4), round(float(d[1]), 4), 0.0, round(float(rng.uniform(-np.pi, np.pi)), 4))
    start = d - u * 0.25                                      # where the hand starts the sweep
    for _ in range(1000):
        x, y = rng.uniform(0.3, 0.66), rng.uniform(-0.32, 0.32)
        p = np.array([x, y])
        if (reach[0] <= np.hypot(x, y) <= reach[1] and np.linalg.norm(p - d) > 0.25
                and np.linalg.norm(p - [pan.x, pan.y]) > 0.3
                and segment_clear(Pose(*start), [pan.x, pan.y], Pose(x, y), clearance=0.2)):
            yaw = float(np.arctan2(u[1], u[0]) + rng.uniform(-0.4, 0.4))
            stick = Pose(round(float(x), 4), round(float(y), 4), 0.0, round(yaw, 4))
            break
    else:
        raise TaskError(f"{where}: no place for the broom")
    tail = d - u * (SWEEP_TAIL + scene.object(broom).resolved_size[0])
    way = np.linspace(tail, [pan.x, pan.y], int(np.ceil(np.linalg.norm(tail - [pan.x, pan.y]) / 0.02)) + 1)
    return {dustpan: pan, debris: rubbish, broom: stick}, way


SWEEP_TAIL = 0.05
"""m behind the debris where the broom's head comes down (the expert's: its half extent + 5 cm)."""


def fill_cups(scene: SceneSpec, seed: int, source: str = "cup1", target: str = "cup2") -> SceneSpec:
    """A pour's cups: `source` holds 3-6 particles (from the seed), `target` none."""
    n = int(np.random.default_rng([seed, 13]).integers(3, 7))
    return replace_object(replace_object(scene, source, particles=n), target, particles=0)


def A(name: str, *args: str) -> Action:
    return Action(name, *args)


def L(pred: str, *args: str, negated: bool = False) -> Literal:
    return Literal(Atom(pred, *args), negated)


class StackBlocks(Task):
    name = "stack_blocks"
    description = "stack block2 on block1 and block3 on block2"
    kinds = ("block", "block", "block")
    distractor_kinds = ("block", "cup")

    def goal(self, scene):
        return [L("on", "block2", "block1"), L("on", "block3", "block2")]

    def solution(self, scene):
        return [A("pick", "block2"), A("put-on", "block2", "block1"), A("pick", "block3"), A("put-on", "block3", "block2")]


class PickAndLift(Task):
    name = "pick_and_lift"
    description = "pick block1 up and hold it above the target marker"
    kinds = ("block", "marker")
    distractor_kinds = ("block", "cup", "bowl")
    max_distractors = 2

    def goal(self, scene):
        return [L("holding", "block1"), L("above", "block1", "marker1")]

    def solution(self, scene):
        return [A("pick", "block1"), A("lift", "block1", "marker1")]


class SlideBlockToTarget(Task):
    name = "slide_block_to_target"
    description = "push block1 along the table onto the pad"
    kinds = ("block", "pad")
    distance = (0.14, 0.24)   # m from the block's centre to the pad's: a long open-loop push drifts

    def arrange(self, scene, seed):
        """Move the pad to `distance` from block1 in a random direction (in reach, clear of the
        other objects, the pusher's start behind the block in reach too)."""
        rng = np.random.default_rng([seed, 17])
        b = scene.object("block1").pose
        for keep_distractors in (True, False):   # a distractor in every way is dropped
            others = [o.pose for o in scene.objects if o.name not in ("block1", "pad1")] if keep_distractors else []
            for _ in range(500):
                a, d = rng.uniform(-np.pi, np.pi), rng.uniform(*self.distance)
                x, y = b.x + d * np.cos(a), b.y + d * np.sin(a)
                behind = np.hypot(b.x - 0.07 * np.cos(a), b.y - 0.07 * np.sin(a))
                if (self.reach[0] <= np.hypot(x, y) <= self.reach[1] and behind <= self.reach[1] + 0.04
                        and abs(y) <= 0.35
                        and all(np.hypot(x - o.x, y - o.y) > 0.13 and segment_clear(b, (x, y), o) for o in others)):
                    pad = scene.object("pad1").pose
                    if not keep_distractors:
                        scene = SceneSpec(tuple(o for o in scene.objects if o.name in ("block1", "pad1")),
                                          scene.robot_q, scene.gripper, scene.table_height)
                    return replace_object(scene, "pad1", pose=Pose(round(float(x), 4), round(float(y), 4), pad.z, pad.yaw))
        raise TaskError(f"{self.name}(seed={seed}): no place for the pad")

    def goal(self, scene):
        return [L("on", "block1", "pad1")]

    def solution(self, scene):
        return [A("slide-on", "block1", "pad1")]


class TurnTap(Task):
    name = "turn_tap"
    description = "grasp the tap's lever and turn it on"
    kinds = ("tap",)

    def goal(self, scene):
        return [L("open", "tap1")]

    def solution(self, scene):
        return [A("grasp", "tap1"), A("turn-on", "tap1")]


class SweepToDustpan(Task):
    name = "sweep_to_dustpan"
    description = "pick the broom up and sweep the debris into the dustpan"
    kinds = ("broom", "debris", "dustpan")
    max_distractors = 0

    def arrange(self, scene, seed):
        poses, _ = sweep_layout(scene, np.random.default_rng([seed, 19]), self.reach, f"{self.name}(seed={seed})")
        for name, pose in poses.items():
            scene = replace_object(scene, name, pose=pose)
        return scene

    def goal(self, scene):
        return [L("in", "debris1", "dustpan1")]

    def solution(self, scene):
        return [A("pick", "broom1"), A("sweep", "broom1", "debris1", "dustpan1")]


class MeatOffGrill(Task):
    name = "meat_off_grill"
    description = "take the steak off the grill and put it on the table"
    kinds = ("grill",)
    distractor_kinds = ("block",)

    def arrange(self, scene, seed):
        rng = np.random.default_rng([seed, 11])
        g = scene.object("grill1")
        c, s = np.cos(g.pose.yaw), np.sin(g.pose.yaw)
        height = g.resolved_size[2]
        meats = []
        for kind, name, offset in (("steak", "steak1", -0.07), ("chicken", "chicken1", 0.08)):
            dx = offset + rng.uniform(-0.01, 0.01)
            meats.append(ObjectSpec(kind, name, Pose(round(g.pose.x + c * dx, 4), round(g.pose.y + s * dx, 4), height,
                                                    round(float(g.pose.yaw + rng.uniform(-0.3, 0.3)), 4))))
        return SceneSpec(scene.objects + tuple(meats), scene.robot_q, scene.gripper, scene.table_height)

    def goal(self, scene):
        return [L("ground", "steak1"), L("on", "steak1", "grill1", negated=True)]

    def solution(self, scene):
        return [A("pick-from", "steak1", "grill1"), A("place", "steak1")]


class StackWine(Task):
    name = "stack_wine"
    description = "put the bottle into the rack"
    kinds = ("bottle", "rack")
    max_distractors = 0

    def goal(self, scene):
        return [L("in", "bottle1", "rack1")]

    def solution(self, scene):
        return [A("pick", "bottle1"), A("put-in", "bottle1", "rack1")]


class PushButtons(Task):
    name = "push_buttons"
    description = "press button1 and button3"
    kinds = ("button", "button", "button")
    max_distractors = 0

    def goal(self, scene):
        return [L("open", "button1"), L("open", "button3")]

    def solution(self, scene):
        return [A("push", "button1"), A("push", "button3")]


class CloseJar(Task):
    name = "close_jar"
    description = "put the lid on jar1"
    kinds = ("lid", "jar", "jar")
    max_distractors = 0

    def goal(self, scene):
        return [L("on", "lid1", "jar1"), L("open", "jar1", negated=True)]

    def solution(self, scene):
        return [A("pick", "lid1"), A("screw-in", "lid1", "jar1")]


class PourFromCupToCup(Task):
    name = "pour_from_cup_to_cup"
    description = "pour the particles of cup1 into cup2"
    kinds = ("cup", "cup")
    reach = (0.45, 0.66)   # the side grasp and the wrist roll need room in front of the base

    def arrange(self, scene, seed):
        return fill_cups(scene, seed)

    def goal(self, scene):
        return [L("empty", "cup2", negated=True), L("empty", "cup1")]

    def solution(self, scene):
        return [A("pick", "cup1"), A("pour", "cup1", "cup2")]


class OpenDrawer(Task):
    name = "open_drawer"
    description = "grasp the drawer's handle and pull it open"
    kinds = ("drawer",)
    reach = (0.55, 0.72)   # the handle is 15 cm in front of the cabinet and moves 15 cm closer

    def goal(self, scene):
        return [L("open", "drawer1")]

    def solution(self, scene):
        return [A("grasp", "drawer1"), A("open-drawer", "drawer1")]


TASKS: dict[str, Task] = {t.name: t() for t in (
    StackBlocks, PickAndLift, SlideBlockToTarget, TurnTap, SweepToDustpan, MeatOffGrill, StackWine,
    PushButtons, CloseJar, PourFromCupToCup, OpenDrawer)}


def task_names() -> list[str]:
    """The eleven tasks."""
    return list(TASKS)


def composition_names() -> list[str]:
    from sim.tasks.compositions import COMPOSITIONS
    return list(COMPOSITIONS)


def get_task(name: str) -> Task:
    """One of the eleven tasks, a composition or a random composition (`random-v<version>-<seed>`), by name."""
    from sim.tasks.compositions import COMPOSITIONS
    found = TASKS.get(name) or COMPOSITIONS.get(name)
    if found is None and name.startswith("random-"):
        from sim.tasks.random_compositions import by_name
        return by_name(name)
    if found is None:
        raise KeyError(f"unknown task {name!r}; tasks: {', '.join(TASKS)}; compositions: {', '.join(COMPOSITIONS)}")
    return found
