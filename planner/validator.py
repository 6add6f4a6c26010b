"""An independent plan validator: applies each action to the lifted PDDL semantics.

It shares nothing with grounding or search (only the parsed domain and problem), so it checks
them: every action must exist, take objects of the right types and have its precondition true;
the goal must hold at the end. ``python -m planner.validator DOMAIN PROBLEM PLAN``.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

from .pddl import Domain, PDDLError, Problem, parse_domain, parse_problem
from .symbols import Action


@dataclass(frozen=True)
class Validation:
    ok: bool
    message: str
    failed_step: int | None = None            # 0-based index of the failing action
    final_state: frozenset = frozenset()
    cost: int | None = None                   # the plan's metric value (its length without a metric)

    def __bool__(self) -> bool:
        return self.ok


class NotApplicable(ValueError):
    """An action cannot be applied in a state; the message says why."""


def _bind(domain: Domain, objects: dict[str, str], action: Action):
    """The action's schema and the function grounding its lifted atoms (tuples) under the
    parameters' binding; NotApplicable when the action is unknown or mistyped."""
    s = next((x for x in domain.schemas if x.name == action.name), None)
    if s is None:
        raise NotApplicable(f"no action '{action.name}' in domain '{domain.name}'")
    if len(action.args) != len(s.parameters):
        raise NotApplicable(f"'{s.name}' takes {len(s.parameters)} argument(s)")
    binding = {}
    for (var, typ), obj in zip(s.parameters, action.args):
        if obj not in objects:
            raise NotApplicable(f"unknown object '{obj}'")
        if not domain.is_subtype(objects[obj], typ):
            raise NotApplicable(f"'{obj}' is a {objects[obj]}, parameter {var} needs a {typ}")
        binding[var] = obj

    def ground(atom):
        return (atom[0],) + tuple(binding.get(t, t) for t in atom[1:])
    ground.binding = binding
    return s, ground


def action_effects(domain: Domain, objects: dict[str, str], action: Action) -> tuple[frozenset, frozenset]:
    """(added, deleted) ground atoms (tuples) of ``action``, whatever the state: what a belief
    predicts through. NotApplicable when the action is unknown or mistyped."""
    s, g = _bind(domain, objects, action)
    return frozenset(map(g, s.add)), frozenset(map(g, s.delete))


def action_preconditions(domain: Domain, objects: dict[str, str], action: Action) -> tuple[frozenset, frozenset]:
    """(positive, negative) ground precondition atoms (tuples) of ``action``: what it depends on.
    NotApplicable when the action is unknown or mistyped."""
    s, g = _bind(domain, objects, action)
    return frozenset(map(g, s.precondition.positive)), frozenset(map(g, s.precondition.negative))


def apply_action(domain: Domain, objects: dict[str, str], state: frozenset | set,
                 action: Action) -> frozenset:
    """The state after ``action`` (ground atoms as tuples), by the lifted PDDL semantics.

    ``objects`` maps every object and constant to its type. Raises `NotApplicable` when the
    action is unknown, mistyped or its precondition is false. The integration layer uses this
    to predict an action's effects and to compare them with what is observed.
    """
    s, g = _bind(domain, objects, action)
    binding = g.binding
    pre = s.precondition
    for a in pre.positive:
        if g(a) not in state:
            raise NotApplicable(f"precondition ({' '.join(g(a))}) is false")
    for a in pre.negative:
        if g(a) in state:
            raise NotApplicable(f"precondition (not ({' '.join(g(a))})) is false")
    for x, y in pre.equal:
        if binding.get(x, x) != binding.get(y, y):
            raise NotApplicable(f"precondition (= {x} {y}) is false")
    for x, y in pre.unequal:
        if binding.get(x, x) == binding.get(y, y):
            raise NotApplicable(f"precondition (not (= {x} {y})) is false")
    return frozenset((set(state) - {g(a) for a in s.delete}) | {g(a) for a in s.add})


def validate(domain: Domain, problem: Problem, plan: list[Action]) -> Validation:
    objects = {**domain.constants, **problem.objects}
    state = frozenset(problem.init)
    cost = 0
    for k, action in enumerate(plan):
        try:
            state = apply_action(domain, objects, state, action)
            s = domain.schema(action.name)
            cost += problem.action_cost(s, dict(zip((p for p, _ in s.parameters), action.args)))
        except NotApplicable as e:
            return Validation(False, f"step {k + 1} {action}: {e}", k, state)
        except PDDLError as e:
            return Validation(False, f"step {k + 1} {action}: {e.message}", k, state)
    goal = problem.goal
    for a in goal.positive:
        if a not in state:
            return Validation(False, f"goal ({' '.join(a)}) is false after the plan", None, state)
    for a in goal.negative:
        if a in state:
            return Validation(False, f"goal (not ({' '.join(a)})) is false after the plan", None, state)
    for x, y in goal.equal:
        if x != y:
            return Validation(False, f"goal (= {x} {y}) is false", None, state)
    for x, y in goal.unequal:
        if x == y:
            return Validation(False, f"goal (not (= {x} {y})) is false", None, state)
    return Validation(True, f"plan valid: {len(plan)} action(s), cost {cost}", None, state, cost)


def read_plan(text: str, file: str | None = None) -> list[Action]:
    """IPC plan text: one ``(action arg ...)`` per line, ``;`` starts a comment."""
    plan = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split(";", 1)[0].strip()
        if not line:
            continue
        try:
            plan.append(Action.parse(line))
        except ValueError as e:
            raise PDDLError(str(e), file, n) from None
    return plan


def validate_files(domain_file: str, problem_file: str, plan_file: str) -> Validation:
    domain = parse_domain(domain_file)
    problem = parse_problem(problem_file, domain)
    try:
        with open(plan_file, encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        raise PDDLError(f"cannot read plan: {e.strerror}", plan_file) from None
    return validate(domain, problem, read_plan(text, plan_file))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m planner.validator",
                                 description="Check a plan against a PDDL domain and problem. "
                                             "Exit 0 if valid, 1 if not, 31 on bad input.")
    ap.add_argument("domain")
    ap.add_argument("problem")
    ap.add_argument("plan", help="IPC plan file: one (action arg ...) per line")
    args = ap.parse_args(argv)
    try:
        v = validate_files(args.domain, args.problem, args.plan)
    except PDDLError as e:
        print(f"error: {e}", file=sys.stderr)
        return 31
    print(v.message)
    return 0 if v.ok else 1


if __name__ == "__main__":
    sys.exit(main())
