"""`Task`: the base class of every tabletop task."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Sequence

import numpy as np

from planner import Action, Literal, load_domain, make_problem, solve
from sim.predicates import true_atoms
from sim.scene import HELDOUT_COLORS, ObjectSpec, SceneSpec, random_scene
from sim.snapshot import WorldSnapshot


SETTLE = 0.3
"""Seconds of physics before the first observation: a scene file's stacked objects come to rest
(grounded at time 0, a block stacked in a file touches neither its support nor the table)."""


@dataclass(frozen=True)
class SceneVariation:
    """How an evaluation split departs from the scenes training sees (the defaults: not at all)."""

    colors: str = "train"          # "train": sim.scene.TRAIN_COLORS; "heldout": HELDOUT_COLORS only
    extra_distractors: int = 0     # > 0: exactly max_distractors + this many distractors

    def __post_init__(self):
        if self.colors not in ("train", "heldout"):
            raise ValueError(f"colors must be 'train' or 'heldout', got {self.colors!r}")
        if self.extra_distractors < 0:
            raise ValueError(f"extra_distractors must be >= 0, got {self.extra_distractors}")


class TaskError(RuntimeError):
    """A task cannot be set up or planned (the message says which task and seed)."""


class Task:
    """A task: `kinds` are the objects its goal names (scene order, names kind + index), plus
    0..`max_distractors` distractors drawn from `distractor_kinds`; colours and poses come from
    `sim.scene.random_scene` with the same seed."""

    name: ClassVar[str]
    kinds: ClassVar[tuple[str, ...]]
    distractor_kinds: ClassVar[tuple[str, ...]] = ("block",)
    max_distractors: ClassVar[int] = 1
    description: ClassVar[str] = ""
    reach: ClassVar[tuple[float, float]] = (0.35, 0.66)
    """Object centres lie this far (m, horizontally) from the robot's base: where the expert's
    top-down keypoints are inside the Panda's reach (`sim.scene.random_scene(reach=...)`)."""

    def scene(self, seed: int, variation: SceneVariation = SceneVariation()) -> SceneSpec:
        rng = np.random.default_rng([seed, 7])
        n = int(rng.integers(0, self.max_distractors + 1))
        if variation.extra_distractors:
            n = self.max_distractors + variation.extra_distractors
        extra = tuple(rng.choice(self.distractor_kinds, n)) if n else ()
        colors = HELDOUT_COLORS if variation.colors == "heldout" else None
        try:
            scene = random_scene(seed, self.kinds + tuple(str(k) for k in extra), reach=self.reach, colors=colors)
        except Exception as err:
            raise TaskError(f"{self.name}(seed={seed}): {err}") from None
        return self.arrange(scene, seed)

    def arrange(self, scene: SceneSpec, seed: int) -> SceneSpec:
        """Adjust a random scene (stack objects, set joints); the default keeps it."""
        return scene

    def goal(self, scene: SceneSpec) -> list[Literal]:
        raise NotImplementedError

    def solution(self, scene: SceneSpec) -> list[Action]:
        """The expert's symbolic solution from the task's initial state."""
        raise NotImplementedError

    def objects(self, scene: SceneSpec) -> dict[str, str]:
        return {o.name: o.pddl_type for o in scene.objects}

    def achieved(self, scene: SceneSpec, snapshot: WorldSnapshot) -> bool:
        """Whether every goal literal holds in the symbolic state of `snapshot`."""
        atoms = true_atoms(snapshot)
        return all(g.holds(atoms) for g in self.goal(scene))

    def success(self, world) -> bool:
        """Whether the goal holds in the physics world now (via its symbolic state)."""
        return self.achieved(world.scene, world.snapshot())


def plan_for(task: Task, scene: SceneSpec, snapshot: WorldSnapshot, time_limit: float = 20.0) -> list[Action]:
    """The planner's plan from the grounded state of `snapshot` to the task's goal (TaskError if none)."""
    return plan_from(task, scene, true_atoms(snapshot), time_limit)


def plan_from(task: Task, scene: SceneSpec, atoms, time_limit: float = 20.0) -> list[Action]:
    """The planner's plan from the true `atoms` (an iterable of `planner.Atom`) to the task's goal
    (TaskError if none)."""
    domain = load_domain("tabletop")
    problem = make_problem(domain, task.objects(scene), atoms, task.goal(scene), name=task.name)
    result = solve(domain, problem, time_limit=time_limit)
    if not result.solved:
        raise TaskError(f"{task.name}: no plan ({result.status.name.lower()}: {result.message})")
    return result.plan


def settled_world(scene: SceneSpec, settle: float = SETTLE, cameras=None):
    """A camera-less `World` of `scene` after `settle` s of physics (stacks come to rest, contacts form)."""
    from sim.world import World, WorldConfig
    world = World(scene, WorldConfig(cameras=cameras))
    world.step(settle)
    return world


def nominal_plan(task: Task, scene: SceneSpec) -> list[Action]:
    """The planner's plan from `scene`'s start state once it has settled in physics."""
    return plan_for(task, scene, settled_world(scene).snapshot())


def replace_object(scene: SceneSpec, name: str, **changes) -> SceneSpec:
    objs = []
    for o in scene.objects:
        if o.name == name:
            d = {f: getattr(o, f) for f in ("kind", "name", "pose", "color", "size", "joint", "particles")}
            d.update(changes)
            o = ObjectSpec(**d)
        objs.append(o)
    return SceneSpec(tuple(objs), scene.robot_q, scene.gripper, scene.table_height)


def names_of(scene: SceneSpec, kind: str) -> Sequence[str]:
    return [o.name for o in scene.objects if o.kind == kind]
