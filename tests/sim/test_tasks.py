"""Tasks: seeded scenes, goals over the scene's objects, expert solutions the planner agrees with."""
from __future__ import annotations

import numpy as np
import pytest

from planner import load_domain, make_problem
from planner.validator import validate
from sim.expert import supports
from sim.predicates import true_atoms
from sim.tasks import TASKS, get_task, plan_for
from sim.world import World, WorldConfig

# Actions the expert has no keypoint generator for (see docs/dataset.md): none left.
UNSUPPORTED: dict[str, set[str]] = {}


def test_the_eleven_tasks_cover_every_action_of_the_domain():
    assert len(TASKS) == 11
    actions = {s.name for s in load_domain("tabletop").schemas}
    used = {a.name for t in TASKS.values() for a in t.solution(t.scene(0))}
    assert used == actions
    with pytest.raises(KeyError, match="stack_blocks"):
        get_task("stack_block")


@pytest.mark.parametrize("name", ["stack_wine", "open_drawer"])
def test_task_scenes_stay_within_the_arms_reach(name):
    task = get_task(name)
    lo, hi = task.reach
    for seed in range(20):
        for o in task.scene(seed).objects:
            assert lo <= np.hypot(o.pose.x, o.pose.y) <= hi, (seed, o.name)


def test_slide_pad_is_placed_near_the_block():
    task = get_task("slide_block_to_target")
    for seed in range(20):
        scene = task.scene(seed)
        b, p = scene.object("block1").pose, scene.object("pad1").pose
        assert task.distance[0] <= np.hypot(b.x - p.x, b.y - p.y) <= task.distance[1]


@pytest.mark.parametrize("name", list(TASKS))
def test_scene_goal_solution_and_plan(name):
    task = get_task(name)
    scene = task.scene(0)
    assert task.scene(0) == scene and task.scene(1) != scene
    objects = task.objects(scene)
    for lit in task.goal(scene):
        assert set(lit.atom.args) <= set(objects), lit
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.3)
    snap = world.snapshot()
    assert not task.achieved(scene, snap), "the goal already holds at the start"
    domain = load_domain("tabletop")
    problem = make_problem(domain, objects, true_atoms(snap), task.goal(scene), name=name)
    check = validate(domain, problem, task.solution(scene))
    assert check.ok, f"the expert solution is not a valid plan from the grounded state: {check.message}"
    plan = plan_for(task, scene, snap)
    assert validate(domain, problem, plan).ok
    missing = {a.name for a in supports(plan)}
    assert missing == UNSUPPORTED.get(name, set()), f"expert cannot execute {missing} of {plan}"
