"""Tasks: seeded scenes, goals over the scene's objects, expert solutions the planner agrees with."""
from __future__ import annotations

import pytest

from planner import load_domain, make_problem
from planner.validator import validate
from sim.expert import supports
from sim.predicates import true_atoms
from sim.tasks import TASKS, get_task, plan_for
from sim.world import World, WorldConfig

# Actions the expert has no keypoint generator for yet (see docs/dataset.md): their tasks are
# defined and planned, but not demonstrated.
UNSUPPORTED = {"turn_tap": {"grasp", "turn-on"}, "open_drawer": {"grasp", "open-drawer"},
               "sweep_to_dustpan": {"sweep"}, "pour_from_cup_to_cup": {"pour"}}


def test_the_eleven_tasks_cover_every_action_of_the_domain():
    assert len(TASKS) == 11
    actions = {s.name for s in load_domain("tabletop").schemas}
    used = {a.name for t in TASKS.values() for a in t.solution(t.scene(0))}
    assert used == actions
    with pytest.raises(KeyError, match="stack_blocks"):
        get_task("stack_block")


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
