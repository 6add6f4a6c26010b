"""Landmarks: atomic and disjunctive ones are real landmarks, and the count uses them."""
from planner.instantiate import instantiate
from planner.heuristics.landmarks import LandmarkCount, LandmarkGraph
from planner.pddl import parse_domain_text, parse_problem_text
from planner.task import bits

DELIVERY = """(define (domain delivery)
  (:requirements :strips :typing)
  (:types truck place parcel)
  (:predicates (at ?t - truck ?p - place) (in ?x - parcel ?p - place) (loaded ?x - parcel ?t - truck)
               (delivered ?x - parcel))
  (:action drive :parameters (?t - truck ?a ?b - place) :precondition (at ?t ?a)
    :effect (and (at ?t ?b) (not (at ?t ?a))))
  (:action load :parameters (?x - parcel ?t - truck ?p - place)
    :precondition (and (at ?t ?p) (in ?x ?p)) :effect (and (loaded ?x ?t) (not (in ?x ?p))))
  (:action deliver :parameters (?x - parcel ?t - truck)
    :precondition (and (loaded ?x ?t) (at ?t home)) :effect (and (delivered ?x) (not (loaded ?x ?t))))
  (:constants home - place))
"""
PROBLEM = """(define (problem p) (:domain delivery)
  (:objects t1 t2 - truck depot shop - place x - parcel)
  (:init (at t1 depot) (at t2 depot) (in x shop))
  (:goal (delivered x)))
"""


def _task():
    d = parse_domain_text(DELIVERY)
    return instantiate(d, parse_problem_text(PROBLEM, d))


def _plans(task, limit=6):
    """Every state sequence of every plan up to ``limit`` steps (brute force)."""
    out = []

    def walk(state, path, depth):
        if task.is_goal(state):
            out.append(path + [state])
            return
        if depth == limit:
            return
        for o in task.applicable(state):
            walk(task.operators[o].apply(state), path + [state], depth + 1)
    walk(task.init, [], 0)
    return out


def test_landmarks_hold_on_every_plan_and_some_are_disjunctive():
    task = _task()
    g = LandmarkGraph(task)
    names = {task.atoms[a] for a in g.landmarks if a < g.n_atoms}
    assert "(delivered x)" in names
    disj = [{task.atoms[a] for a in d} for d in g.disjunctive]
    # some truck has to be at the shop and some truck at home; which one is free
    assert {"(at t1 shop)", "(at t2 shop)"} in disj and {"(at t1 home)", "(at t2 home)"} in disj
    plans = _plans(task)
    assert plans
    for states in plans:   # a landmark is true in some state of every plan
        for lm in g.landmarks:
            atoms = (lm,) if lm < g.n_atoms else tuple(g.disjunctive[lm - g.n_atoms])
            assert any(s >> a & 1 for s in states for a in atoms), task.atoms[atoms[0]]


def test_the_landmark_count_counts_disjunctive_landmarks_and_progresses():
    task = _task()
    h = LandmarkCount(task)
    s = task.init
    h.notify(None, None, s)
    h0, _ = h.evaluate(s, bits(s))
    assert h0 == len(h.graph.landmarks) - sum(1 for a in h.graph.landmarks if a < h.graph.n_atoms
                                               and task.init >> a & 1)
    drive = next(o for o, op in enumerate(task.operators) if op.name == "(drive t2 depot shop)")
    t = task.operators[drive].apply(s)
    h.notify(s, drive, t)
    assert h.evaluate(t, bits(t))[0] == h0 - 1   # "some truck at the shop" is now reached
    # preferred: operators achieving a landmark with no unreached predecessor (a truck to the
    # shop or home); loading needs a truck at the shop first
    _, pref = h.evaluate(s, bits(s), task.applicable(s))
    assert drive in pref and all(task.operators[o].schema == "drive" for o in pref)
