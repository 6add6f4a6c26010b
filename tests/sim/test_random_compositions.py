"""Random compositions: the same per seed and version, goals the planner reaches from the layout's
start state (checked against physics on a few), every listed state class in 200 draws."""
from __future__ import annotations

import numpy as np
import pytest

from common.seeds import UNIT_TESTS
from planner import load_domain, make_problem
from planner.validator import validate
from sim.expert import supports
from sim.predicates import true_atoms
from sim.tasks import CURRENT_VERSION, RandomComposition, get_task, plan_for, random_composition, settled_world
from sim.tasks.base import TaskError, plan_from
from sim.tasks import random_compositions
from sim.tasks.random_compositions import SKILLS, by_name, draw, parse_name, task_name

SEEDS = [UNIT_TESTS + i for i in range(200)]
SPATIAL = {"left", "right", "front", "behind"}
FIXTURES = {"pad", "marker", "grill", "rack", "jar", "bowl", "button", "tap", "drawer"}


@pytest.fixture(scope="module")
def drawn():
    """(task, scene of its own seed) for the 200 seeds."""
    return [(t, t.scene(t.seed)) for t in map(random_composition, SEEDS)]


def classes(task: RandomComposition, scene) -> set[str]:
    """The state classes a composition's goal reaches, read from its atoms (and its scene's kinds)."""
    goal = task.goal(scene)
    kind = {o.name: o.kind for o in scene.objects}
    pos = [g.atom for g in goal if not g.negated]
    found = set()
    if any(a.predicate == "in" and kind[a.args[1]] == "bowl" for a in pos):
        found.add("in bowl")
    drawers = {a.args[0] for a in pos if a.predicate == "open" and kind[a.args[0]] == "drawer"}
    if any(a.predicate == "in" and a.args[1] in drawers for a in pos):
        found.add("in opened drawer")
    on = {a.args[1]: a.args[0] for a in pos if a.predicate == "on" and kind[a.args[0]] == kind[a.args[1]] == "block"}
    for bottom in set(on) - set(on.values()):
        height, top = 1, bottom
        while top in on:
            top, height = on[top], height + 1
        found.add(f"tower of {height}")
    if any(a.predicate == "on" and kind[a.args[0]] == "lid" and kind[a.args[1]] == "jar" for a in pos) \
            and any(g.negated and g.atom.predicate == "open" and kind[g.atom.args[0]] == "jar" for g in goal):
        found.add("lid on jar")
    cups = {g.atom.args[0] for g in goal if g.negated and g.atom.predicate == "empty" and kind[g.atom.args[0]] == "cup"}
    if cups and any(kind[x] != "cup" for g in goal for x in g.atom.args):
        found.add("pour then more")
    if any(a.predicate == "in" and kind[a.args[1]] == "dustpan" for a in pos) and FIXTURES & set(kind.values()):
        found.add("sweep beside fixtures")
    pressed = any(a.predicate == "open" and kind[a.args[0]] in ("button", "tap") for a in pos)
    picked = any(a.predicate in ("on", "in", "holding", "ground") for a in pos)
    if pressed and picked:
        found.add("buttons or taps with picks")
    return found


def test_the_same_composition_per_seed_and_version():
    seed = SEEDS[3]
    fresh = random_compositions.compose   # not the cached one
    a, b = fresh(seed), fresh(seed)
    assert a.name == b.name == task_name(seed) == f"random-v{CURRENT_VERSION}-{seed}"
    assert a.recipe == b.recipe and a.scene(5) == b.scene(5) and a.scene(5) != a.scene(6)
    assert get_task(a.name) is random_composition(seed) and parse_name(a.name) == (CURRENT_VERSION, seed)
    assert fresh(seed + 1).recipe != a.recipe
    # version 1 is frozen: a change to any of its compositions is a new version
    assert [(random_composition(s).kinds, [str(g) for g in random_composition(s).recipe.goal]) for s in (0, 1)] == [
        (("block", "pad", "broom", "debris", "dustpan"), ["(on block1 pad1)", "(in debris1 dustpan1)", "(holding broom1)"]),
        (("bowl", "block", "tap", "block", "block", "grill"),
         ["(in block1 bowl1)", "(open tap1)", "(on block2 block3)", "(ground steak1)"]),
    ]


def test_names_that_are_no_composition_are_refused():
    for name in ("random-v9-1", "random-v1-x", "random-1"):
        with pytest.raises(KeyError, match="random-v<version>-<seed>"):
            get_task(name)
    with pytest.raises(ValueError, match="unknown generator version"):
        next(draw(1, version=9))
    assert by_name("random-v1-5") is random_composition(5)


def test_every_goal_is_reached_by_the_planner_from_its_start_state(drawn):
    domain = load_domain("tabletop")
    for task, scene in drawn:
        goal = task.goal(scene)
        assert 2 <= len(goal) <= 4, task.name
        atoms = task.start_atoms(scene)
        objects = task.objects(scene)
        assert {x for g in goal for x in g.atom.args} <= set(objects), task.name
        assert not all(g.holds(atoms) for g in goal), f"{task.name}: the goal holds at the start"
        plan = plan_from(task, scene, atoms)
        check = validate(domain, make_problem(domain, objects, atoms, goal, name=task.name), plan)
        assert check.ok, f"{task.name}: {check.message}"
        assert not supports(plan), f"{task.name}: the expert has no keypoints for {supports(plan)}"


def test_the_state_classes_all_occur_in_200_draws(drawn):
    seen: dict[str, int] = {}
    for task, scene in drawn:
        for c in classes(task, scene):
            seen[c] = seen.get(c, 0) + 1
    wanted = {"in bowl", "in opened drawer", "tower of 3", "tower of 4", "lid on jar", "pour then more",
              "sweep beside fixtures", "buttons or taps with picks"}
    assert wanted <= set(seen), f"missing {wanted - set(seen)} (seen {seen})"
    used = {p.skill for task, _ in drawn for p in task.recipe.parts}
    assert {s.name for s in SKILLS} - {"tower", "pour"} <= used


def test_scenes_place_in_reach_for_other_episode_seeds(drawn):
    """Every object the arm acts on lies in its reach (the meat lies on the grill, a pad where the push
    ends); the drawer where `open_drawer`'s lies."""
    for task, _ in drawn[:50]:
        for seed in (UNIT_TESTS + 500, UNIT_TESTS + 501):
            for o in task.scene(seed).objects:
                lo, hi = get_task("open_drawer").reach if o.kind == "drawer" else task.reach
                if o.kind not in ("steak", "chicken", "pad"):
                    assert lo <= np.hypot(o.pose.x, o.pose.y) <= hi, (task.name, seed, o.name)


def test_the_settled_start_state_is_the_layouts_and_the_planner_reaches_the_goal(drawn):
    """Physics on compositions that together use every skill: the settled scene's symbolic state
    (spatial relations aside) is `start_atoms`, and the planner reaches the goal from it."""
    chosen, skills = [], set()
    for task, scene in drawn:
        new = {p.skill for p in task.recipe.parts} - skills
        if new:
            chosen.append((task, scene))
            skills |= new
    assert len(chosen) <= 12
    for task, scene in chosen:
        world = settled_world(scene)
        snap = world.snapshot()
        real = {a for a in true_atoms(snap) if a.predicate not in SPATIAL}
        assert real == set(task.start_atoms(scene)), (task.name, real ^ set(task.start_atoms(scene)))
        assert plan_for(task, scene, snap)


def test_an_infeasible_draw_is_skipped(monkeypatch):
    """`random_composition` keeps the first draw whose scene places and whose goal is reached."""
    seed = SEEDS[0]
    drawn = draw(seed)
    first, second = next(drawn), next(drawn)
    assert random_composition(seed).recipe == first
    monkeypatch.setattr(random_compositions, "feasible", lambda task: task.recipe != first)
    assert random_compositions.compose(seed).recipe == second

    class Crowded(RandomComposition):
        def arrange(self, scene, seed):
            raise TaskError("no room")

    assert not random_compositions.feasible(Crowded(first))
