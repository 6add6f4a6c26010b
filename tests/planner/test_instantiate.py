"""Grounding by relaxed reachability, checked against a brute-force enumeration."""
import itertools

import pytest

from planner import load_domain, parse_problem
from planner.instantiate import Unsolvable, instantiate
from planner.pddl import DOMAINS_DIR, parse_domain_text, parse_problem_text


def brute_force_reachable_ops(domain, problem):
    """Every type-correct binding, kept if relaxed-reachable: a fixpoint over all tuples."""
    objects = {**domain.constants, **problem.objects}
    fluent = domain.fluent_predicates()
    facts = set(problem.init)
    ops = set()
    changed = True
    while changed:
        changed = False
        for s in domain.schemas:
            doms = [[o for o, t in objects.items() if domain.is_subtype(t, typ)] for _, typ in s.parameters]
            for args in itertools.product(*doms):
                b = dict(zip((p for p, _ in s.parameters), args))
                g = lambda a: (a[0],) + tuple(b.get(t, t) for t in a[1:])
                pre = s.precondition
                if not all(g(a) in facts for a in pre.positive):
                    continue
                if any(a[0] not in fluent and g(a) in problem.init for a in pre.negative):
                    continue
                if any(b.get(x, x) != b.get(y, y) for x, y in pre.equal):
                    continue
                if any(b.get(x, x) == b.get(y, y) for x, y in pre.unequal):
                    continue
                if (s.name, args) not in ops:
                    ops.add((s.name, args))
                    changed = True
                    facts |= {g(a) for a in s.add}
    return ops, facts


@pytest.mark.parametrize("name, size, seed", [("blocksworld", 4, 1), ("gripper", 3, 2),
                                              ("logistics", 2, 3), ("miconic", 3, 4),
                                              ("rovers-lite", 3, 5), ("ferry", 3, 6)])
def test_reachable_operators_match_brute_force(instance, name, size, seed):
    d, p = instance(name, size, seed)
    task = instantiate(d, p)
    ops, facts = brute_force_reachable_ops(d, p)
    ours = {(op.schema, op.args) for op in task.operators}
    # ours drops operators that change nothing; every one of ours is reachable
    assert ours <= ops
    no_effect = ops - ours
    fluent = d.fluent_predicates()
    for sname, args in no_effect:
        s = d.schema(sname)
        b = dict(zip((x for x, _ in s.parameters), args))
        g = lambda a: (a[0],) + tuple(b.get(t, t) for t in a[1:])
        adds = {g(a) for a in s.add} - {g(a) for a in s.precondition.positive}
        dels = {g(a) for a in s.delete if g(a) in facts} - {g(a) for a in s.add}
        assert not adds and not dels, (sname, args)
    # static atoms are compiled away: only fluent atoms (and complements) remain
    assert all(a.strip("()").split()[0] in fluent or a.startswith("(not ") for a in task.atoms)


def test_grounding_is_reachability_not_a_cartesian_product():
    # a long chain: only the moves along the chain are reachable from the start
    n = 30
    dom = parse_domain_text("""(define (domain chain) (:requirements :strips :typing)
      (:types node) (:predicates (at ?n - node) (edge ?a ?b - node))
      (:action go :parameters (?a ?b - node) :precondition (and (at ?a) (edge ?a ?b))
        :effect (and (at ?b) (not (at ?a)))))""")
    nodes = " ".join(f"n{i}" for i in range(n))
    edges = " ".join(f"(edge n{i} n{i+1})" for i in range(n - 1))
    prob = parse_problem_text(f"(define (problem p) (:domain chain) (:objects {nodes} - node)"
                              f" (:init (at n0) {edges}) (:goal (at n{n-1})))", dom)
    task = instantiate(dom, prob)
    assert len(task.operators) == n - 1            # not n*n
    assert all("edge" not in a for a in task.atoms)  # static, compiled away


def test_negative_preconditions_become_complement_atoms():
    d = load_domain("tabletop")
    p = parse_problem(DOMAINS_DIR + "/tabletop/push_buttons.pddl", d)
    task = instantiate(d, p)
    push = [op for op in task.operators if op.schema == "push"]
    assert len(push) == 3
    for op in push:
        names = [task.atoms[i] for i in op.pre]
        assert f"(not (open {op.args[0]}))" in names
        assert f"(not (open {op.args[0]}))" in [task.atoms[i] for i in op.delete]
    # complements start true exactly where the atom is false
    assert all(task.atoms[i] != "(open button1)" for i in range(len(task.atoms)) if task.init >> i & 1)


def test_unreachable_goal_is_unsolvable_at_grounding():
    d = load_domain("tabletop")
    p = parse_problem_text("""(define (problem p) (:domain tabletop) (:objects b - block t - tap)
      (:init (free)) (:goal (holding b)))""", d)   # b is neither clear nor on the ground
    with pytest.raises(Unsolvable, match="holding b"):
        instantiate(d, p)
