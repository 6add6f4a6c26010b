"""Grounding by relaxed reachability, as Fast Downward's translator explores.

Atoms are processed from a queue, starting with the initial state. When an atom is taken, every
action schema precondition it unifies with is joined with the atoms processed so far; each
complete binding is a reachable ground operator whose add effects join the queue. A binding is
therefore found exactly once, when its last precondition atom is processed, and no object tuple
is enumerated blindly (only parameters that occur in no positive precondition range over their
type). Negative preconditions are ignored while exploring (a sound over-approximation) and
compiled into complement atoms afterwards. Static predicates (never changed by an action) are
checked during the join and vanish from the task.
"""
from __future__ import annotations

from collections import defaultdict, deque
from dataclasses import dataclass

from .pddl import Domain, Problem, Schema
from .task import Operator, Task


class Unsolvable(Exception):
    """The task has no plan, known before search (a goal is not even relaxed-reachable)."""


@dataclass(frozen=True)
class _Cond:
    pred: str
    terms: tuple[str, ...]      # variables "?x" or constants


class _Plan:
    """Join order for one (schema, trigger precondition) pair."""

    def __init__(self, schema: Schema, trigger: int | None, conds: list[_Cond]) -> None:
        self.schema = schema
        self.trigger = conds[trigger] if trigger is not None else None
        bound = {t for t in self.trigger.terms if t.startswith("?")} if self.trigger else set()
        rest = [c for i, c in enumerate(conds) if i != trigger]
        order = []
        while rest:  # most-bound condition next: membership tests before scans
            best = max(rest, key=lambda c: (sum(t in bound or not t.startswith("?") for t in c.terms)
                                            / max(1, len(c.terms)), -len(c.terms)))
            rest.remove(best)
            order.append(best)
            bound |= {t for t in best.terms if t.startswith("?")}
        self.rest = order
        self.free_params = [(p, t) for p, t in schema.parameters if p not in bound]


class _Facts:
    """Processed atoms, with per-position indexes for the join."""

    def __init__(self) -> None:
        self.sets: dict[str, set[tuple[str, ...]]] = defaultdict(set)
        self.lists: dict[str, list[tuple[str, ...]]] = defaultdict(list)   # in processing order
        self.index: dict[tuple[str, int, str], list[tuple[str, ...]]] = defaultdict(list)

    def add(self, pred: str, args: tuple[str, ...]) -> None:
        self.sets[pred].add(args)
        self.lists[pred].append(args)
        for i, v in enumerate(args):
            self.index[(pred, i, v)].append(args)


def _unify(terms: tuple[str, ...], args: tuple[str, ...], binding: dict[str, str]) -> dict[str, str] | None:
    """The new variable bindings that make ``terms`` equal ``args`` under ``binding``, or None."""
    new: dict[str, str] = {}
    for t, v in zip(terms, args):
        if t.startswith("?"):
            b = binding.get(t) or new.get(t)
            if b is None:
                new[t] = v
            elif b != v:
                return None
        elif t != v:
            return None
    return new


def instantiate(domain: Domain, problem: Problem, check=None) -> Task:
    """Reachable ground operators and atoms of a problem, as a STRIPS `Task` over atom ids.

    ``check`` (optional) is called now and then; it may raise to stop (time/memory limits).
    """
    objects = {**domain.constants, **problem.objects}
    of_type: dict[str, list[str]] = defaultdict(list)
    for o, t in sorted(objects.items()):
        cur, seen = t, set()
        while cur not in seen:
            of_type[cur].append(o)
            seen.add(cur)
            if cur == "object":
                break
            cur = domain.types.get(cur, "object")
    type_sets = {t: frozenset(v) for t, v in of_type.items()}
    for u, members in domain.unions.items():   # (either a b): the objects of a or of b
        type_sets[u] = frozenset().union(*(type_sets.get(m, frozenset()) for m in members))
    fluent = domain.fluent_predicates()

    # join plans: for each predicate, the (schema, trigger index) pairs it can trigger
    triggers: dict[str, list[_Plan]] = defaultdict(list)
    no_pre: list[_Plan] = []
    for s in domain.schemas:
        conds = [_Cond(a[0], a[1:]) for a in s.precondition.positive]
        if not conds:
            no_pre.append(_Plan(s, None, conds))
            continue
        for i, c in enumerate(conds):
            if c not in conds[:i]:
                triggers[c.pred].append(_Plan(s, i, conds))

    facts = _Facts()
    queue: deque[tuple[str, ...]] = deque(sorted(problem.init))
    seen_atoms: set[tuple[str, ...]] = set(problem.init)
    static_true = {a for a in problem.init if a[0] not in fluent}
    found: dict[tuple[str, tuple[str, ...]], None] = {}
    param_type = {s.name: dict(s.parameters) for s in domain.schemas}

    def emit(schema: Schema, binding: dict[str, str]) -> None:
        pt = param_type[schema.name]
        for p, typ in pt.items():
            if binding[p] not in type_sets.get(typ, ()):
                return
        val = binding.get
        pre = schema.precondition
        for a, b in pre.equal:
            if val(a, a) != val(b, b):
                return
        for a, b in pre.unequal:
            if val(a, a) == val(b, b):
                return
        for a in pre.negative:
            if a[0] not in fluent and (a[0],) + tuple(val(t, t) for t in a[1:]) in static_true:
                return
        args = tuple(binding[p] for p, _ in schema.parameters)
        key = (schema.name, args)
        if key in found:
            return
        found[key] = None
        for a in schema.add:
            g = (a[0],) + tuple(val(t, t) for t in a[1:])
            if g not in seen_atoms:
                seen_atoms.add(g)
                queue.append(g)

    def extend(plan: _Plan, k: int, binding: dict[str, str]) -> None:
        if k == len(plan.rest):
            if plan.free_params:
                _free(plan, 0, binding)
            else:
                emit(plan.schema, binding)
            return
        c = plan.rest[k]
        terms = c.terms
        bound_pos = [(i, binding.get(t, t) if t.startswith("?") else t) for i, t in enumerate(terms)
                     if not t.startswith("?") or t in binding]
        if len(bound_pos) == len(terms):
            if tuple(v for _, v in bound_pos) in facts.sets.get(c.pred, ()):
                extend(plan, k + 1, binding)
            return
        if bound_pos:
            i0, v0 = bound_pos[0]
            cands = facts.index.get((c.pred, i0, v0), ())
        else:
            cands = facts.lists.get(c.pred, ())
        for args in cands:
            new = _unify(terms, args, binding)
            if new is None:
                continue
            binding.update(new)
            extend(plan, k + 1, binding)
            for t in new:
                del binding[t]

    def _free(plan: _Plan, j: int, binding: dict[str, str]) -> None:
        if j == len(plan.free_params):
            emit(plan.schema, binding)
            return
        p, typ = plan.free_params[j]
        for o in of_type.get(typ, ()):
            binding[p] = o
            _free(plan, j + 1, binding)
        binding.pop(p, None)

    for plan in no_pre:
        _free(plan, 0, {})
    processed = 0
    while queue:
        atom = queue.popleft()
        processed += 1
        if check is not None and processed % 256 == 0:
            check()
        pred, args = atom[0], atom[1:]
        facts.add(pred, args)
        for plan in triggers.get(pred, ()):
            binding = _unify(plan.trigger.terms, args, {})
            if binding is not None:
                extend(plan, 0, binding)

    return _build_task(domain, problem, found, seen_atoms, static_true, fluent)


def _build_task(domain: Domain, problem: Problem, found, reachable, static_true, fluent) -> Task:
    reach_fluent = sorted(a for a in reachable if a[0] in fluent)
    ids: dict[tuple[str, ...], int] = {a: i for i, a in enumerate(reach_fluent)}
    names = ["(" + " ".join(a) + ")" for a in reach_fluent]
    complement: dict[int, int] = {}

    def neg_id(a: tuple[str, ...]) -> int | None:
        """Id of the complement of a reachable atom (created on first use); None if a is never true."""
        i = ids.get(a)
        if i is None:
            return None
        if i not in complement:
            complement[i] = len(names)
            names.append(f"(not {names[i]})")
        return complement[i]

    # goal
    goal: list[int] = []
    g = problem.goal
    for a, b in g.equal:
        if a != b:
            raise Unsolvable(f"goal (= {a} {b}) is false")
    for a, b in g.unequal:
        if a == b:
            raise Unsolvable(f"goal (not (= {a} {b})) is false")
    for a in g.positive:
        if a[0] not in fluent:
            if a not in static_true:
                raise Unsolvable(f"goal ({' '.join(a)}) is static and false")
        elif a not in ids:
            raise Unsolvable(f"goal ({' '.join(a)}) is unreachable even ignoring delete effects")
        else:
            goal.append(ids[a])
    for a in g.negative:
        if a[0] not in fluent:
            if a in static_true:
                raise Unsolvable(f"goal (not ({' '.join(a)})) is static and false")
        else:
            n = neg_id(a)
            if n is not None:
                goal.append(n)

    schemas = {s.name: s for s in domain.schemas}
    raw_ops = []
    order = {s.name: i for i, s in enumerate(domain.schemas)}
    for (sname, args) in sorted(found, key=lambda k: (order[k[0]], k[1])):
        s = schemas[sname]
        binding = dict(zip((p for p, _ in s.parameters), args))
        val = binding.get

        def gr(a):
            return (a[0],) + tuple(val(t, t) for t in a[1:])
        pre = [ids[gr(a)] for a in s.precondition.positive if a[0] in fluent]
        neg = []
        for a in s.precondition.negative:
            if a[0] in fluent:
                n = neg_id(gr(a))
                if n is not None:
                    neg.append(n)
        add = {ids[gr(a)] for a in s.add}
        dele = {ids[x] for x in (gr(a) for a in s.delete) if x in ids} - add
        raw_ops.append((s, args, pre, neg, add, dele))

    ops: list[Operator] = []
    for s, args, pre, neg, add, dele in raw_ops:
        add_c = {complement[d] for d in dele if d in complement}
        del_c = {complement[a] for a in add if a in complement}
        pre_all = tuple(sorted(set(pre) | set(neg)))
        # an add effect the precondition already requires changes nothing
        add_all = tuple(sorted((add | add_c) - set(pre_all)))
        del_all = tuple(sorted(dele | del_c))
        if not add_all and not del_all:
            continue  # changes nothing
        cost = problem.action_cost(s, dict(zip((p for p, _ in s.parameters), args)))
        ops.append(Operator(s.name, args, pre_all, add_all, del_all, cost))

    init = 0
    for a in problem.init:
        if a in ids:
            init |= 1 << ids[a]
    for i, c in complement.items():
        if not init >> i & 1:
            init |= 1 << c
    return Task(names, init, tuple(sorted(set(goal))), ops)
