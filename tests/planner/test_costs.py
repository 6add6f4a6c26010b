"""Action costs as in IPC 2008+: constants and static functions, metric semantics, optimality."""
import heapq
import random
import subprocess
import sys

import pytest

from planner import PDDLError, Status, solve, validate
from planner.instantiate import instantiate
from planner.pddl import parse_domain_text, parse_problem_text

ROADS = """(define (domain roads)
  (:requirements :strips :typing :action-costs)
  (:types place)
  (:predicates (at ?p - place) (road ?a ?b - place) (visited ?p - place))
  (:functions (total-cost) - number (length ?a ?b - place) - number)
  (:action drive :parameters (?a ?b - place)
    :precondition (and (at ?a) (road ?a ?b))
    :effect (and (at ?b) (not (at ?a)) (visited ?b) (increase (total-cost) (length ?a ?b))))
  (:action teleport :parameters (?a ?b - place)
    :precondition (at ?a)
    :effect (and (at ?b) (not (at ?a)) (increase (total-cost) 50)))
  (:action wait :parameters (?a - place) :precondition (at ?a) :effect (visited ?a)))
"""


def roads_problem(n: int, seed: int, metric: bool = True):
    """A random road graph over n places; returns (problem text, edges {(a, b): length})."""
    rng = random.Random(seed)
    places = [f"p{i}" for i in range(n)]
    edges = {}
    for i in range(n):
        for j in rng.sample(range(n), 3):
            if i != j:
                edges[(places[i], places[j])] = rng.randint(0, 20)
    init = ["(at p0)"] + [f"(road {a} {b})" for a, b in edges] + \
        [f"(= (length {a} {b}) {v})" for (a, b), v in edges.items()]
    text = (f"(define (problem r{seed}) (:domain roads) (:objects {' '.join(places)} - place)"
            f" (:init {' '.join(init)}) (:goal (at p{n - 1}))"
            + (" (:metric minimize (total-cost))" if metric else "") + ")")
    return text, edges


def dijkstra(n: int, edges: dict) -> int:
    """Cheapest way from p0 to the last place: roads at their length, or a teleport for 50."""
    dist = {"p0": 0}
    queue = [(0, "p0")]
    goal = f"p{n - 1}"
    while queue:
        d, a = heapq.heappop(queue)
        if a == goal:
            return d
        if d > dist[a]:
            continue
        steps = [(b, v) for (x, b), v in edges.items() if x == a] + [(f"p{i}", 50) for i in range(n)]
        for b, v in steps:
            if b != a and d + v < dist.get(b, float("inf")):
                dist[b] = d + v
                heapq.heappush(queue, (d + v, b))
    raise AssertionError("unreachable")


def test_costs_come_from_constants_and_functions_and_missing_effects_cost_nothing():
    d = parse_domain_text(ROADS)
    assert d.functions == {"length": ("place", "place")}
    assert d.schema("drive").cost == (("length", "?a", "?b"),)
    assert d.schema("teleport").cost == (50,) and d.schema("wait").cost == ()
    text, edges = roads_problem(5, 1)
    task = instantiate(d, parse_problem_text(text, d))
    costs = {op.name: op.cost for op in task.operators}
    for (a, b), v in edges.items():
        if f"(drive {a} {b})" in costs:
            assert costs[f"(drive {a} {b})"] == v
    assert costs["(teleport p0 p3)"] == 50 and costs["(wait p0)"] == 0
    # without a metric every action costs 1, as in Fast Downward
    plain, _ = roads_problem(5, 1, metric=False)
    assert {op.cost for op in instantiate(d, parse_problem_text(plain, d)).operators} == {1}


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("alias", ["optimal", "astar-hmax", "bfs"])
def test_optimal_configurations_find_the_cheapest_plan(seed, alias):
    d = parse_domain_text(ROADS)
    text, edges = roads_problem(7, seed)
    p = parse_problem_text(text, d)
    r = solve(d, p, alias=alias)
    v = validate(d, p, r.plan)
    assert r.solved and v.ok
    assert r.cost == v.cost == dijkstra(7, edges)


def test_lama_first_searches_by_steps_and_reports_the_real_cost():
    d = parse_domain_text(ROADS)
    text, edges = roads_problem(7, 3)
    p = parse_problem_text(text, d)
    r = solve(d, p)   # lama-first, cost_type=one as in Fast Downward
    assert r.solved and r.cost == validate(d, p, r.plan).cost


def test_a_cost_function_without_a_value_is_bad_input(tmp_path):
    d = parse_domain_text(ROADS)
    p = parse_problem_text("(define (problem x) (:domain roads) (:objects a b - place)"
                           " (:init (at a) (road a b)) (:goal (at b)) (:metric minimize (total-cost)))", d)
    r = solve(d, p)
    assert r.status is Status.BAD_INPUT and "(length a b)" in r.message
    (tmp_path / "d.pddl").write_text(ROADS)
    (tmp_path / "p.pddl").write_text(p.to_pddl())
    out = subprocess.run([sys.executable, "-m", "planner", tmp_path / "d.pddl", tmp_path / "p.pddl"],
                         capture_output=True, text=True)
    assert out.returncode == 31 and "Traceback" not in out.stderr


@pytest.mark.parametrize("text, what", [
    (ROADS.replace("(length ?a ?b - place) - number", "(where ?a - place) - place"), "object fluents"),
    (ROADS.replace("(increase (total-cost) (length ?a ?b))", "(increase (total-cost) (speed ?a))"),
     "not a declared function"),
    (ROADS.replace("(increase (total-cost) (length ?a ?b))", "(increase (total-cost) (length ?a))"),
     "takes 2 argument"),
    (ROADS.replace("(increase (total-cost) 50)", "(increase (total-cost) -5)"), "non-negative"),
])
def test_bad_cost_declarations_are_rejected(text, what):
    with pytest.raises(PDDLError, match=what):
        parse_domain_text(text, "roads.pddl")


def test_numeric_init_and_metric_round_trip_through_to_pddl():
    d = parse_domain_text(ROADS)
    p = parse_problem_text(roads_problem(6, 2)[0], d)
    again = parse_problem_text(p.to_pddl(), d)
    assert again.numeric == p.numeric and again.metric and again.init == p.init
    with pytest.raises(PDDLError, match="non-negative integers"):
        parse_problem_text("(define (problem q) (:domain roads) (:objects a - place)"
                           " (:init (= (length a a) 1.5)) (:goal (at a)))", d)
