"""The numba kernels compute exactly what the Python relaxation computes, so switching is safe."""
import random

import pytest

from planner import SearchConfig, solve
from planner.instantiate import instantiate
from planner import warmup
from planner.kernels import INF as KERNEL_INF, Kernels, SuccessorKernel
from planner.heuristics.lmcut import LMCut
from planner.heuristics.relaxation import INF, FFHeuristic, RelaxedTask
from planner.search import lazy_greedy_search
from planner.task import bits

INSTANCES = [("blocksworld", 8, 1), ("logistics", 4, 2), ("rovers-lite", 4, 3), ("miconic", 5, 4),
             ("ferry", 4, 5), ("gripper", 4, 6)]


def _walk(task, rng, steps=25):
    """States along a random walk from the initial state (dead ends included where they occur)."""
    s = task.init
    out = [s]
    for _ in range(steps):
        app = task.applicable(s, bits(s))
        if not app:
            break
        s = task.operators[rng.choice(app)].apply(s)
        out.append(s)
    return out


def _with_random_costs(task, rng):
    for op in task.operators:
        op.cost = rng.randint(0, 4)   # zero-cost operators included
    task.unit_cost = False
    return task


def _task(instance, name, size, seed, costs):
    """The grounded instance (with random costs if asked) and the seeded generator for its walk."""
    rng = random.Random(seed)
    task = instantiate(*instance(name, size, seed))
    if costs == "random":
        _with_random_costs(task, rng)
    return task, rng


@pytest.mark.parametrize("name, size, seed", INSTANCES)
@pytest.mark.parametrize("costs", ["unit", "random"])
def test_kernels_agree_with_the_python_exploration(instance, name, size, seed, costs):
    task, rng = _task(instance, name, size, seed, costs)
    relaxed = RelaxedTask(task)
    kernels = Kernels(relaxed)
    python_ff = FFHeuristic(task, compiled=False)
    for s in _walk(task, rng):
        atoms = bits(s)
        for additive in (True, False):
            cost, supp = relaxed.explore(atoms, additive, True)
            kcost, ksupp = kernels.explore(atoms, additive)
            assert [INF if c == KERNEL_INF else int(c) for c in kcost] == cost
            assert ksupp.tolist() == supp
            h = (sum if additive else max)(cost[g] for g in task.goal)
            assert kernels.value(atoms, additive) == (None if h == INF else h)
        app = task.applicable(s, atoms)
        assert kernels.ff(atoms, app) == python_ff.evaluate(s, atoms, app)


@pytest.mark.parametrize("name, size, seed", INSTANCES)
@pytest.mark.parametrize("costs", ["unit", "random"])
def test_lmcut_kernel_agrees_with_the_python_lmcut(instance, name, size, seed, costs):
    task, rng = _task(instance, name, size, seed, costs)
    python, compiled = LMCut(task, compiled=False), LMCut(task, compiled=True)
    assert compiled.kernels is not None and python.kernels is None
    for s in _walk(task, rng, steps=12):
        assert compiled.evaluate(s, bits(s)) == python.evaluate(s, bits(s))


@pytest.mark.parametrize("name, size, seed", INSTANCES)
def test_successor_kernel_agrees_with_the_python_successor_generator(instance, name, size, seed):
    task = instantiate(*instance(name, size, seed))
    kernel = SuccessorKernel(task)
    assert task.kernels is None   # a fresh task generates successors in Python
    for s in _walk(task, random.Random(seed)):
        assert kernel.applicable(bits(s)) == task.applicable(s)


def test_too_few_cost_buckets_are_grown_and_the_result_is_unchanged(instance):
    task = instantiate(*instance("blocksworld", 10, 3))
    kernels = Kernels(RelaxedTask(task))
    atoms = bits(task.init)
    expected = kernels.ff(atoms, task.applicable(task.init))
    kernels._buckets(2)
    assert kernels.ff(atoms, task.applicable(task.init)) == expected
    assert len(kernels.head) > 2


def test_dead_ends_are_reported_by_the_kernels():
    from planner.pddl import parse_domain_text, parse_problem_text
    d = parse_domain_text("(define (domain d) (:predicates (p) (q) (r))"
                          " (:action a :parameters () :precondition (p) :effect (and (q) (not (p))))"
                          " (:action b :parameters () :precondition (and (p) (q)) :effect (r)))")
    p = parse_problem_text("(define (problem x) (:domain d) (:init (p)) (:goal (r)))", d)
    task = instantiate(d, p)
    k = Kernels(RelaxedTask(task))
    assert k.value(bits(task.init), True) == 2 and k.ff(bits(task.init), None) == (2, [])
    a = next(op for op in task.operators if op.schema == "a")
    after = a.apply(task.init)   # p is gone for good: r is unreachable
    assert k.value(bits(after), True) is None and k.value(bits(after), False) is None
    assert k.ff(bits(after), task.applicable(after)) == (None, [])


def test_switching_to_the_kernels_mid_search_changes_nothing(instance, monkeypatch):
    d, p = instance("blocksworld", 14, 2)
    task = instantiate(d, p)
    runs = {}
    for mode in ("python", "compiled", "switch"):
        if mode == "switch":
            monkeypatch.setattr(warmup, "COMPILE_AFTER_S", 0.02)
            h = FFHeuristic(task)
        else:
            h = FFHeuristic(task, compiled=mode == "compiled")
        plan, stats = lazy_greedy_search(task, [h])
        runs[mode] = (plan, stats.expanded, stats.evaluated)
        assert (h.kernels is not None) == (mode != "python")
    assert runs["python"] == runs["compiled"] == runs["switch"]


def test_large_task_solves_with_the_kernels(instance, assert_valid):
    d, p = instance("blocksworld", 30, 4)
    assert_valid(d, p, solve(d, p, SearchConfig("lazy_greedy", ("ff",)), time_limit=120))
